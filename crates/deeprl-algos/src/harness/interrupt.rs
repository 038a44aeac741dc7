//! Ctrl-C: the first press asks training to stop cleanly (checkpoint, plots, exit 0); the
//! second ends the process at once with status 130.
//!
//! [`install_handler`] installs the process-wide handler once (later calls are no-ops);
//! [`interrupted`] is what [`TrainContext::should_stop`](super::callbacks::TrainContext::should_stop)
//! reads.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::error::{HarnessError, Result};

/// What to do on a signal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SignalAction {
    /// First press: ask training to stop at the next check.
    RequestStop,
    /// A later press: the user insists; exit now.
    Exit,
}

/// Counts interrupt signals.
#[derive(Debug, Default)]
pub struct InterruptFlag {
    presses: AtomicUsize,
}

impl InterruptFlag {
    /// A flag that has seen no signal.
    pub const fn new() -> Self {
        Self { presses: AtomicUsize::new(0) }
    }

    /// Records a signal and says what to do about it.
    pub fn on_signal(&self) -> SignalAction {
        if self.presses.fetch_add(1, Ordering::SeqCst) == 0 { SignalAction::RequestStop } else { SignalAction::Exit }
    }

    /// Whether a signal has arrived.
    pub fn is_set(&self) -> bool {
        self.presses.load(Ordering::SeqCst) > 0
    }

    /// Forgets earlier signals (e.g. before a second training run in the same process).
    pub fn clear(&self) {
        self.presses.store(0, Ordering::SeqCst);
    }
}

static FLAG: InterruptFlag = InterruptFlag::new();
static INSTALLED: OnceLock<std::result::Result<(), String>> = OnceLock::new();

/// Installs the Ctrl-C handler for the process, once; later calls return the first result.
pub fn install_handler() -> Result<()> {
    INSTALLED
        .get_or_init(|| {
            ctrlc::set_handler(|| match FLAG.on_signal() {
                SignalAction::RequestStop => {
                    eprintln!(
                        "\ninterrupted: finishing the current update and saving a checkpoint (Ctrl-C again to quit now)"
                    );
                }
                SignalAction::Exit => std::process::exit(130),
            })
            .map_err(|e| e.to_string())
        })
        .clone()
        .map_err(|e| HarnessError::InvalidArgument(format!("cannot install the Ctrl-C handler: {e}")))
}

/// Whether Ctrl-C was pressed since the start (or the last [`clear`]).
pub fn interrupted() -> bool {
    FLAG.is_set()
}

/// Forgets an earlier Ctrl-C.
pub fn clear() {
    FLAG.clear();
}
