//! `--visits`: the training environments' state-visitation map (notes §17), recorded into one
//! shared grid and written into the run directory at the end.

use std::path::Path;

use deeprl_core::Env;

use crate::common::EnvFn;
use crate::harness::run_dir::write_json_atomic;
use crate::harness::{HarnessError, Result};

/// Cells of the visitation map along each axis.
const VISIT_CELLS: usize = 64;

/// A shared visit grid over observation coordinates 0 and 1 of `env_fn`'s environments, and a
/// factory whose environments record into it.
pub(super) fn visit_recorder(env_fn: &EnvFn) -> Result<(deeprl_core::wrappers::SharedVisits, EnvFn)> {
    use deeprl_core::wrappers::{RecordVisits, VisitGrid};
    let space = env_fn()?.observation_space().clone();
    let grid = VisitGrid::for_space(&space, (0, 1), VISIT_CELLS, VISIT_CELLS)
        .map_err(|e| HarnessError::InvalidArgument(format!("--visits: {e}")))?;
    let grid = std::sync::Arc::new(std::sync::Mutex::new(grid));
    let (inner, shared) = (env_fn.clone(), grid.clone());
    let recording: EnvFn =
        std::sync::Arc::new(move || Ok(Box::new(RecordVisits::new(inner()?, shared.clone())) as Box<dyn Env>));
    Ok((grid, recording))
}

/// Writes `visitation.png` (the heatmap) and `visitation.json` (bounds and counts) into `dir`.
pub(super) fn write_visitation(grid: &deeprl_core::wrappers::VisitGrid, title: &str, dir: &Path) -> Result<()> {
    crate::harness::plot::plot_visitation(grid, title, &dir.join("visitation.png"))?;
    let json = serde_json::json!({
        "axes": [grid.axes.0, grid.axes.1],
        "bounds": grid.bounds,
        "width": grid.width,
        "height": grid.height,
        "total": grid.total(),
        "covered_cells": grid.covered(),
        "counts": grid.counts,
    });
    write_json_atomic(&dir.join("visitation.json"), &json)
}
