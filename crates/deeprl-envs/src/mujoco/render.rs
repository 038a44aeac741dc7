//! A software drawing of a MuJoCo model for GIFs, without a window system or OpenGL: an
//! orthographic projection of the geoms (planes, spheres, capsules, cylinders, ellipsoids,
//! boxes), seen from the side or from above, following the torso.

use deeprl_core::render::{Rgb, RgbFrame};
use mujoco_rs::prelude::MjtGeomBase;

use super::SimData;

const WIDTH: usize = 480;
const HEIGHT: usize = 360;
const SKY: Rgb = [214, 226, 240];
const FLOOR: Rgb = [150, 170, 150];
/// Colour of geoms whose material gives none (textured materials).
const DEFAULT_GEOM: Rgb = [204, 153, 102];

/// How a task is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Look down the z axis (planar tasks on the floor) instead of along y.
    pub top_down: bool,
    /// Metres of the scene across the picture's width.
    pub width: f64,
    /// Height (side view) or y (top view) at the picture's centre, in metres.
    pub centre: f64,
    /// Keep the torso (body 1) at the horizontal centre; otherwise the world origin is.
    pub track: bool,
}

impl View {
    /// A side view (x right, z up) `width` metres across, centred at height `centre`,
    /// following the torso.
    pub const fn side(width: f64, centre: f64) -> Self {
        Self { top_down: false, width, centre, track: true }
    }

    /// A side view that stays on the world origin (for tasks fixed to a rail or a hinge).
    pub const fn fixed_side(width: f64, centre: f64) -> Self {
        Self { top_down: false, width, centre, track: false }
    }

    /// A view from above (x right, y up) `width` metres across; `track` follows the torso.
    pub const fn top(width: f64, track: bool) -> Self {
        Self { top_down: true, width, centre: 0.0, track }
    }
}

fn to_rgb(c: [f32; 4]) -> Rgb {
    let channel = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [channel(c[0]), channel(c[1]), channel(c[2])]
}

/// The colour MuJoCo's renderer would mostly show: the geom's own rgba when set, else its
/// material's, else a neutral tan for textured materials.
fn geom_colour(data: &SimData, geom: usize) -> Option<Rgb> {
    let model = data.model();
    let rgba = model.geom_rgba()[geom];
    if rgba[3] <= 0.0 {
        return None;
    }
    let matid = model.geom_matid()[geom];
    let default_rgba = [0.5, 0.5, 0.5, 1.0];
    if matid < 0 || rgba != default_rgba {
        return Some(to_rgb(rgba));
    }
    let mat = model.mat_rgba()[matid as usize];
    Some(if mat == [1.0, 1.0, 1.0, 1.0] { DEFAULT_GEOM } else { to_rgb(mat) })
}

/// Convex hull of a few points (Andrew's monotone chain), counter-clockwise.
fn convex_hull(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0);
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(pts.len() + 1);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> =
            if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Draws the current state of `data`.
pub(crate) fn draw(data: &SimData, view: View) -> RgbFrame {
    let model = data.model();
    let mut frame = RgbFrame::new(WIDTH, HEIGHT, if view.top_down { FLOOR } else { SKY });
    let scale = WIDTH as f64 / view.width;
    // Screen axes: (u, v) = (x, z) from the side, (x, y) from above; depth is along the
    // viewing direction (y from the side, with the viewer at -y; z from above).
    let (v_axis, depth_axis) = if view.top_down { (1, 2) } else { (2, 1) };
    let torso = data.xpos().get(1).copied().unwrap_or([0.0; 3]);
    let centre_u = if view.track { torso[0] } else { 0.0 };
    let centre_v = if view.top_down && view.track { torso[1] } else { view.centre };
    let to_screen = |p: [f64; 3]| {
        (WIDTH as f64 / 2.0 + (p[0] - centre_u) * scale, HEIGHT as f64 / 2.0 - (p[v_axis] - centre_v) * scale)
    };
    let project = |v: [f64; 3]| (v[0] * scale, -v[v_axis] * scale);

    let types = model.geom_type();
    let groups = model.geom_group();
    let mut order: Vec<(f64, usize)> = (0..types.len())
        .filter(|&g| groups[g] < 3)
        .map(|g| {
            let depth = data.geom_xpos()[g][depth_axis];
            // Far first: from the side larger y is farther, from above lower z is.
            (if view.top_down { depth } else { -depth }, g)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));

    for (_, g) in order {
        let Some(colour) = geom_colour(data, g) else { continue };
        let pos = data.geom_xpos()[g];
        let m = data.geom_xmat()[g];
        let size = model.geom_size()[g];
        let column = |j: usize| [m[j], m[3 + j], m[6 + j]];
        let centre = to_screen(pos);
        match types[g] {
            // From above the floor is the background; from the side it fills below the horizon.
            MjtGeomBase::mjGEOM_PLANE if !view.top_down => {
                frame.fill_rect(0.0, centre.1, WIDTH as f64, HEIGHT as f64, FLOOR);
            }
            MjtGeomBase::mjGEOM_SPHERE => frame.fill_circle(centre.0, centre.1, size[0] * scale, colour),
            MjtGeomBase::mjGEOM_CAPSULE | MjtGeomBase::mjGEOM_CYLINDER => {
                let axis = project(column(2));
                let half = size[1];
                let a = (centre.0 + axis.0 * half, centre.1 + axis.1 * half);
                let b = (centre.0 - axis.0 * half, centre.1 - axis.1 * half);
                let width = (2.0 * size[0] * scale).max(1.0);
                frame.draw_line(a, b, width, colour);
                frame.fill_circle(a.0, a.1, width / 2.0, colour);
                frame.fill_circle(b.0, b.1, width / 2.0, colour);
            }
            MjtGeomBase::mjGEOM_ELLIPSOID => {
                // The outline of an ellipsoid under an orthographic projection A = P R diag(s)
                // is the ellipse {A w : |w| = 1} = {L c : |c| = 1} with L Lᵀ = A Aᵀ.
                let cols: Vec<(f64, f64)> = (0..3)
                    .map(|j| {
                        let c = project(column(j));
                        (c.0 * size[j], c.1 * size[j])
                    })
                    .collect();
                let m11: f64 = cols.iter().map(|c| c.0 * c.0).sum();
                let m12: f64 = cols.iter().map(|c| c.0 * c.1).sum();
                let m22: f64 = cols.iter().map(|c| c.1 * c.1).sum();
                let l11 = m11.sqrt().max(1e-9);
                let l21 = m12 / l11;
                let l22 = (m22 - l21 * l21).max(0.0).sqrt();
                let outline: Vec<(f64, f64)> = (0..32)
                    .map(|k| {
                        let t = std::f64::consts::TAU * f64::from(k) / 32.0;
                        let (c, s) = (t.cos(), t.sin());
                        (centre.0 + l11 * c, centre.1 + l21 * c + l22 * s)
                    })
                    .collect();
                frame.fill_polygon(&outline, colour);
            }
            MjtGeomBase::mjGEOM_BOX => {
                let mut corners = Vec::with_capacity(8);
                for k in 0..8 {
                    let sign = |bit: usize| if k & (1 << bit) == 0 { -1.0 } else { 1.0 };
                    let mut offset = (0.0, 0.0);
                    for (j, half) in size.iter().enumerate() {
                        let c = project(column(j));
                        offset.0 += c.0 * sign(j) * half;
                        offset.1 += c.1 * sign(j) * half;
                    }
                    corners.push((centre.0 + offset.0, centre.1 + offset.1));
                }
                frame.fill_polygon(&convex_hull(corners), colour);
            }
            _ => {}
        }
    }
    frame
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_square_with_an_inner_point() {
        let hull = convex_hull(vec![(0.0, 0.0), (1.0, 0.0), (0.5, 0.5), (1.0, 1.0), (0.0, 1.0)]);
        assert_eq!(hull.len(), 4);
        assert!(!hull.contains(&(0.5, 0.5)));
    }
}
