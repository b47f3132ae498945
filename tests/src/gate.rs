//! A real world-model backbone held at a gate the test opens, so tests of shutdown, anytime
//! budgets and cancellation know what is in flight without watching a clock.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

use pelican_engine::EngineError;
use pelican_engine::model_version::ModelVersion;
use pelican_engine::world_model::{FinishedCandidate, ModelLimits, RolloutJob, WorldModelBackbone};

/// Wraps a loaded backbone: with `pass` 0 a job waits at the gate before it starts; otherwise
/// its first `pass` finished candidates go out at once and the next waits until the test opens
/// the gate (or drops [`GateControl`]), then the rest follow.
pub struct GatedBackbone {
    inner: Box<dyn WorldModelBackbone>,
    pass: usize,
    entered: Sender<()>,
    release: Mutex<Receiver<()>>,
    cancelled_at_release: Sender<bool>,
}

/// The test's side of the gate.
pub struct GateControl {
    /// One message per job that reached the model thread.
    entered: Mutex<Receiver<()>>,
    release: Mutex<Sender<()>>,
    /// Whether the job had been cancelled when the gate let it go on.
    cancelled_at_release: Mutex<Receiver<bool>>,
}

impl GateControl {
    /// Lets one held candidate through.
    pub fn open(&self) {
        let _ = self.release.lock().expect("gate lock").send(());
    }

    /// Waits until the candidate let through by [`GateControl::open`] went on, and says whether
    /// its job had been cancelled by then.
    pub fn cancelled_at_release(&self) -> bool {
        self.cancelled_at_release
            .lock()
            .expect("gate lock")
            .recv()
            .expect("the held job goes on after the gate opens")
    }

    /// Waits (off the async runtime) until a job has reached the model thread.
    pub async fn wait_entered(self: &Arc<Self>) {
        let this = self.clone();
        tokio::task::spawn_blocking(move || this.entered.lock().expect("gate lock").recv())
            .await
            .expect("gate wait task")
            .expect("a job reaches the gated backbone");
    }
}

impl GatedBackbone {
    pub fn new(inner: Box<dyn WorldModelBackbone>, pass: usize) -> (Self, GateControl) {
        let (entered_tx, entered) = channel();
        let (release, release_rx) = channel();
        let (cancelled_tx, cancelled_at_release) = channel();
        (
            Self {
                inner,
                pass,
                entered: entered_tx,
                release: Mutex::new(release_rx),
                cancelled_at_release: cancelled_tx,
            },
            GateControl {
                entered: Mutex::new(entered),
                release: Mutex::new(release),
                cancelled_at_release: Mutex::new(cancelled_at_release),
            },
        )
    }
}

impl WorldModelBackbone for GatedBackbone {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn limits(&self) -> &ModelLimits {
        self.inner.limits()
    }
    fn versions(&self) -> &[ModelVersion] {
        self.inner.versions()
    }
    fn run(
        &self,
        job: &RolloutJob,
        emit: &mut dyn FnMut(FinishedCandidate) -> Result<(), EngineError>,
    ) -> Result<(), EngineError> {
        let _ = self.entered.send(());
        // The inner backbone sees the caller's cancellation only once the gate has opened, so
        // it always reaches the gate, however slow the machine (a cancel seen earlier would
        // stop it before the held candidate and leave the test waiting).
        let inner_cancel = Arc::new(AtomicBool::new(false));
        let inner_job = RolloutJob {
            request: job.request.clone(),
            task: job.task,
            deadline: job.deadline,
            cancel: inner_cancel.clone(),
            submitted: job.submitted,
        };
        let hold = || {
            let _ = self.release.lock().expect("gate lock").recv();
            let cancelled = job.cancel.load(Ordering::SeqCst);
            let _ = self.cancelled_at_release.send(cancelled);
            inner_cancel.store(cancelled, Ordering::SeqCst);
        };
        if self.pass == 0 {
            hold();
        }
        let mut emitted = 0;
        let mut gated = |candidate: FinishedCandidate| {
            if emitted == self.pass && self.pass > 0 {
                hold();
            }
            emitted += 1;
            emit(candidate)
        };
        self.inner.run(&inner_job, &mut gated)
    }
}
