//! The coordinator's shared state: one [`Coordinator`] in an `Arc`, used by the gRPC services, the HTTP
//! endpoints and the scheduler's clock. Its operations live in `jobs.rs`, `workers.rs`, `exchange.rs`,
//! `checkpoints.rs` and `scheduler.rs`.

pub mod admission;
pub mod checkpoints;
pub mod events;
pub mod exchange;
pub mod histogram;
pub mod jobs;
pub mod live;
pub mod refusals;
pub mod registry;
pub mod rendezvous;
pub mod reported;
pub mod retention;
pub mod scheduler;
pub mod workers;

use crate::error::CoordError;
use crate::grpc::connections::OpenConnections;
use crate::state::events::{Event, EventBus};
use crate::state::live::LiveView;
use crate::state::refusals::Refusals;
use crate::state::registry::{LiveWorker, Registry};
use crate::state::rendezvous::Rendezvous;
use crate::store::blobs::BlobStore;
use crate::store::records::{now_ms, JobRecord, JobState};
use crate::store::sled_store::SledStore;
use crate::store::Store;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// How the coordinator runs.
#[derive(Clone, Debug)]
pub struct Config {
    /// Holds `store/` (sled) and `checkpoints/` (blobs).
    pub data_dir: PathBuf,
    /// Dataset paths of submitted specs must lie inside one of these (empty = anywhere, but they must exist).
    pub data_roots: Vec<PathBuf>,
    /// A worker silent for this long is lost; its job pauses.
    pub heartbeat_timeout: Duration,
    /// The job quota and the worker memory budget submissions are checked against.
    pub limits: admission::Limits,
}

impl Config {
    /// How often workers are asked to heartbeat: several beats fit in one timeout.
    pub fn heartbeat_interval(&self) -> Duration {
        (self.heartbeat_timeout / 5).clamp(Duration::from_millis(100), Duration::from_secs(5))
    }
}

pub struct Coordinator {
    pub config: Config,
    pub store: Arc<dyn Store>,
    pub blobs: BlobStore,
    pub rendezvous: Rendezvous,
    pub events: EventBus,
    pub live: LiveView,
    /// What the service refused (calls, connections, streams), for `/metrics` and the aggregated log.
    pub refusals: Arc<Refusals>,
    /// gRPC connections held now.
    pub connections: OpenConnections,
    registry: Mutex<Registry>,
    grpc_serving: AtomicBool,
}

impl Coordinator {
    /// Open the data directory: the sled store and the blob directory.
    pub fn open(config: Config) -> Result<Arc<Coordinator>, CoordError> {
        let store = SledStore::open(&config.data_dir.join("store"))?;
        let blobs = BlobStore::open(&config.data_dir.join("checkpoints"))?;
        let referenced = store
            .all_checkpoints()?
            .into_iter()
            .map(|c| c.file)
            .collect();
        blobs.remove_unreferenced(&referenced)?;
        Coordinator::with_store(config, Arc::new(store), blobs)
    }

    /// Start from what a store holds. Jobs that were running when the coordinator stopped are paused: their
    /// workers re-register and the scheduler resumes them from their newest checkpoint pair.
    pub fn with_store(
        config: Config,
        store: Arc<dyn Store>,
        blobs: BlobStore,
    ) -> Result<Arc<Coordinator>, CoordError> {
        let mut registry = Registry::default();
        for mut job in store.jobs()? {
            if job.state == JobState::Running {
                let why = "the coordinator restarted";
                match scheduler::restarts_exhausted(&job) {
                    Some(limit) => {
                        job.state = JobState::Failed;
                        job.message = format!("{why}; {limit}");
                    }
                    None => {
                        job.state = JobState::Paused;
                        job.message = format!("{why}; waiting for workers");
                    }
                }
                job.updated_ms = now_ms();
                store.put_job(&job)?;
            }
            registry.jobs.insert(job.id.clone(), job);
        }
        Ok(Arc::new(Coordinator {
            config,
            store,
            blobs,
            rendezvous: Rendezvous::new(),
            events: EventBus::new(1024),
            live: LiveView::default(),
            refusals: Arc::new(Refusals::default()),
            connections: OpenConnections::default(),
            registry: Mutex::new(registry),
            grpc_serving: AtomicBool::new(false),
        }))
    }

    /// The registry, locked. Held only for short, non-async sections.
    pub fn registry(&self) -> MutexGuard<'_, Registry> {
        self.registry
            .lock()
            .expect("registry lock poisoned by a panic")
    }

    /// Write a job's cached record through to the store and tell watchers.
    pub fn persist_job(&self, job: &mut JobRecord) -> Result<(), CoordError> {
        job.updated_ms = now_ms();
        self.store.put_job(job)?;
        self.events.publish(Event::Status {
            job_id: job.id.clone(),
        });
        Ok(())
    }

    /// `persist_job` for per-step counters: no fsync on the exchange path (which holds the registry lock).
    pub fn persist_job_progress(&self, job: &mut JobRecord) -> Result<(), CoordError> {
        job.updated_ms = now_ms();
        self.store.put_job_progress(job)?;
        self.events.publish(Event::Status {
            job_id: job.id.clone(),
        });
        Ok(())
    }

    pub fn persist_worker(&self, worker: &LiveWorker) -> Result<(), CoordError> {
        self.store.put_worker(&worker.record)?;
        Ok(())
    }

    pub fn set_grpc_serving(&self, serving: bool) {
        self.grpc_serving.store(serving, Ordering::SeqCst);
    }

    /// Ready to serve: the store answers and the gRPC server is listening.
    pub fn readiness(&self) -> Result<(), String> {
        self.store.check().map_err(|e| e.to_string())?;
        if !self.grpc_serving.load(Ordering::SeqCst) {
            return Err("the gRPC server is not serving yet".into());
        }
        Ok(())
    }

    /// Periodic work: find lost workers (pausing their jobs) and place waiting jobs.
    pub fn tick(&self, now: Instant) -> Result<(), CoordError> {
        let mut reg = self.registry();
        self.check_liveness(&mut reg, now)?;
        self.schedule(&mut reg)
    }
}

#[cfg(test)]
pub mod testing {
    //! A coordinator on a temporary directory for unit tests.
    use super::*;

    pub fn coordinator(heartbeat_timeout: Duration) -> (tempfile::TempDir, Arc<Coordinator>) {
        let dir = tempfile::tempdir().expect("temp dir");
        let c = Coordinator::open(Config {
            data_dir: dir.path().to_path_buf(),
            data_roots: vec![],
            heartbeat_timeout,
            limits: admission::Limits::default(),
        })
        .expect("open coordinator");
        (dir, c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoordError;
    use crate::state::workers::{HeartbeatAnswer, WorkerInfo};
    use mdd_common::spec::Branch;

    fn info(branch: Branch) -> WorkerInfo {
        WorkerInfo {
            branch,
            device: "cpu".into(),
            version: "test".into(),
            hostname: "h".into(),
            threads: 1,
        }
    }

    #[test]
    fn running_jobs_pause_across_a_restart_and_resume_with_new_workers() {
        let dir = tempfile::tempdir().unwrap();
        let config = Config {
            data_dir: dir.path().to_path_buf(),
            data_roots: vec![],
            heartbeat_timeout: Duration::from_secs(5),
            limits: admission::Limits::default(),
        };
        let t0 = Instant::now();
        let (job, old_worker) = {
            let c = Coordinator::open(config.clone()).unwrap();
            let job = c.submit("[schedule]\nsteps = 5\n").unwrap();
            let sup = c.register(info(Branch::Sup), t0).unwrap();
            c.register(info(Branch::Unsup), t0).unwrap();
            assert!(matches!(
                c.heartbeat(&sup, "", 0, t0).unwrap(),
                HeartbeatAnswer::Assign { .. }
            ));
            assert_eq!(c.job_view(&job).unwrap().record.state, JobState::Running);
            c.store.flush().unwrap();
            (job, sup)
        };
        let c = Coordinator::open(config).unwrap();
        let v = c.job_view(&job).unwrap();
        assert_eq!(v.record.state, JobState::Paused);
        assert!(
            v.record.message.contains("restarted"),
            "{}",
            v.record.message
        );
        assert!(matches!(
            c.heartbeat(&old_worker, "job-x", 1, t0),
            Err(CoordError::NotFound(_))
        ));
        let sup = c.register(info(Branch::Sup), t0).unwrap();
        let unsup = c.register(info(Branch::Unsup), t0).unwrap();
        assert_ne!(sup, old_worker, "ids stay unique across restarts");
        match c.heartbeat(&unsup, "", 0, t0).unwrap() {
            HeartbeatAnswer::Assign { assignment, .. } => assert_eq!(assignment.generation, 2),
            other => panic!("{other:?}"),
        }
        assert_eq!(c.job_view(&job).unwrap().record.state, JobState::Running);
    }
}
