//! `coordinator serve`: the gRPC services (job, worker, reflection, health), the HTTP endpoints and the
//! scheduler's clock over one shared [`Coordinator`], until SIGINT or SIGTERM. gRPC is served over TLS when a
//! certificate and key are given; every client's request rate is limited (a token bucket per IP address),
//! and connections are capped, given a handshake deadline and kept alive with HTTP/2 pings.

use crate::dashboard::gallery_store::SampleBudget;
use crate::dashboard::Dashboard;
use crate::dashboard_access::DashboardAccess;
use crate::grpc::auth::RequireToken;
use crate::grpc::connections::{ConnectionLimits, Incoming};
use crate::grpc::job_service::JobApi;
use crate::grpc::rate_limit::{PerClientLimit, RateLimit};
use crate::grpc::worker_service::WorkerApi;
use crate::http;
use crate::state::{Config, Coordinator};
use anyhow::Context;
use mdd_api::pb;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;

/// HTTP/2 flow-control windows large enough that a 6 MB exchange is not throttled into 64 KB round trips.
const STREAM_WINDOW: u32 = 8 << 20;
const CONNECTION_WINDOW: u32 = 32 << 20;
/// HTTP/2 frames of up to 1 MiB instead of 16 KiB: fewer frames per exchange.
pub const MAX_FRAME: u32 = 1 << 20;

/// The PEM files gRPC is served over TLS with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    /// Certificate chain, the server's own certificate first.
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// How the gRPC server is exposed, beyond its address and token.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ServeOptions {
    /// None = plaintext.
    pub tls: Option<TlsFiles>,
    pub rate_limit: RateLimit,
    /// Who may read the dashboard (default: anyone; `coordinator serve` asks for a login unless told).
    pub dashboard: DashboardAccess,
    pub connections: ConnectionLimits,
    /// Bytes of dashboard sample rows the store keeps.
    pub samples: SampleBudget,
}

/// A coordinator running in this process.
pub struct Running {
    pub core: Arc<Coordinator>,
    pub grpc_addr: SocketAddr,
    pub http_addr: SocketAddr,
    stop: watch::Sender<bool>,
    tasks: Vec<JoinHandle<anyhow::Result<()>>>,
}

impl Running {
    /// Stop serving, wait for the servers to finish and flush the store.
    pub async fn shutdown(self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        for t in self.tasks {
            t.await.context("a server task panicked")??;
        }
        self.core.store.flush()?;
        Ok(())
    }
}

async fn stopped(mut rx: watch::Receiver<bool>) {
    // An error means the sender is gone: stop too.
    let _ = rx.wait_for(|stop| *stop).await;
}

/// Bind both addresses (port 0 picks a free one) and start serving (plaintext, default rate limit).
pub async fn start(
    config: Config,
    grpc_addr: SocketAddr,
    http_addr: SocketAddr,
    auth: RequireToken,
) -> anyhow::Result<Running> {
    start_with(config, grpc_addr, http_addr, auth, ServeOptions::default()).await
}

/// [`start`] with TLS and rate-limit options.
pub async fn start_with(
    config: Config,
    grpc_addr: SocketAddr,
    http_addr: SocketAddr,
    auth: RequireToken,
    options: ServeOptions,
) -> anyhow::Result<Running> {
    // Bad TLS files are reported before anything is opened or bound.
    let tls = match &options.tls {
        Some(f) => Some(mdd_api::tls::server_config(&f.cert, &f.key)?),
        None => None,
    };
    let abort_in_blob = crate::store::fault_hook::abort_in_blob_write()?;
    let core = Coordinator::open(config.clone())
        .with_context(|| format!("opening data directory {}", config.data_dir.display()))?;
    if let Some(n) = abort_in_blob {
        core.blobs.abort_in_write(n);
    }
    let grpc_listener = TcpListener::bind(grpc_addr)
        .await
        .with_context(|| format!("binding the gRPC address {grpc_addr}"))?;
    let http_listener = TcpListener::bind(http_addr)
        .await
        .with_context(|| format!("binding the HTTP address {http_addr}"))?;
    let grpc_addr = grpc_listener.local_addr()?;
    let http_addr = http_listener.local_addr()?;
    let (stop, stop_rx) = watch::channel(false);
    let mut tasks = Vec::new();

    let clock_core = core.clone();
    let mut clock_stop = stop_rx.clone();
    let period =
        (config.heartbeat_timeout / 10).clamp(Duration::from_millis(50), Duration::from_secs(1));
    tasks.push(tokio::spawn(async move {
        let mut every = tokio::time::interval(period);
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = every.tick() => {
                    let now = Instant::now();
                    if let Err(e) = clock_core.tick(now) {
                        tracing::error!(error = %e, "scheduler tick failed");
                    }
                    clock_core.refusals.flush_due(now);
                }
                _ = clock_stop.wait_for(|s| *s) => return Ok(()),
            }
        }
    }));

    // Reflection in both versions (`v1alpha` is all older tools and Python's grpcio-reflection speak).
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .context("building the reflection service")?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()
        .context("building the v1alpha reflection service")?;
    let jobs = pb::job_service_server::JobServiceServer::new(JobApi::new(core.clone()))
        .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(pb::MAX_MESSAGE_BYTES);
    let workers = pb::worker_service_server::WorkerServiceServer::new(WorkerApi::new(core.clone()))
        .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(pb::MAX_MESSAGE_BYTES);
    // grpc.health.v1.Health, for load balancers and Kubernetes gRPC probes: it answers without the token.
    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_serving::<pb::job_service_server::JobServiceServer<JobApi>>()
        .await;
    health
        .set_serving::<pb::worker_service_server::WorkerServiceServer<WorkerApi>>()
        .await;
    if !auth.enabled() {
        tracing::warn!("authentication is off (--no-auth): anyone who reaches {grpc_addr} can submit jobs and register workers");
    }
    let auth = auth.with_refusals(core.refusals.clone());
    let mut builder = tonic::transport::Server::builder();
    if let (Some(tls), Some(files)) = (tls, &options.tls) {
        builder = builder.tls_config(tls).with_context(|| {
            format!(
                "TLS certificate {} and key {}: they do not make a usable server identity (is the key the \
                 certificate's own?)",
                files.cert.display(),
                files.key.display()
            )
        })?;
    }
    let limit = options.rate_limit;
    let conn = options.connections;
    // Every service, health included, behind the per-client rate limit (first, so that a flood of
    // unauthenticated calls is cut off as cheaply as any other); every service but health behind the token.
    use tonic::service::interceptor::InterceptedService;
    let grpc = builder
        .initial_stream_window_size(STREAM_WINDOW)
        .initial_connection_window_size(CONNECTION_WINDOW)
        .max_frame_size(MAX_FRAME)
        .http2_keepalive_interval(Some(conn.keepalive_interval))
        .http2_keepalive_timeout(Some(conn.keepalive_timeout))
        .max_concurrent_streams(Some(conn.max_streams))
        .concurrency_limit_per_connection(conn.max_streams as usize)
        .timeout(conn.request_timeout)
        .layer(tonic::service::InterceptorLayer::new(
            PerClientLimit::with_refusals(limit, core.refusals.clone()),
        ))
        .add_service(health_service)
        .add_service(InterceptedService::new(reflection_v1, auth.clone()))
        .add_service(InterceptedService::new(reflection_v1alpha, auth.clone()))
        .add_service(InterceptedService::new(jobs, auth.clone()))
        .add_service(InterceptedService::new(workers, auth));
    let incoming = Incoming::new(
        grpc_listener,
        conn,
        core.connections.clone(),
        core.refusals.clone(),
    );
    core.set_grpc_serving(true);
    let grpc_stop = stop_rx.clone();
    let grpc_core = core.clone();
    tasks.push(tokio::spawn(async move {
        let health_stop = grpc_stop.clone();
        let draining = async move {
            stopped(health_stop).await;
            // Probes see the services go before the connections drain.
            health
                .set_not_serving::<pb::job_service_server::JobServiceServer<JobApi>>()
                .await;
            health
                .set_not_serving::<pb::worker_service_server::WorkerServiceServer<WorkerApi>>()
                .await;
        };
        let r = grpc
            .serve_with_incoming_shutdown(incoming, async move {
                draining.await;
            })
            .await;
        grpc_core.set_grpc_serving(false);
        r.context("the gRPC server failed")
    }));

    let (dashboard, dashboard_feed) =
        Dashboard::start(core.clone(), stop_rx.clone(), options.samples)?;
    tasks.push(dashboard_feed);
    let app = http::router(core.clone(), &dashboard, &options.dashboard);
    if options.dashboard == DashboardAccess::Anonymous && !http_addr.ip().is_loopback() {
        tracing::warn!(%http_addr, "the dashboard is anonymous on a non-loopback address: anyone who reaches it reads every job's spec, errors, workers and images");
    }
    let http_stop = stop_rx.clone();
    tasks.push(tokio::spawn(async move {
        axum::serve(http_listener, app)
            .with_graceful_shutdown(stopped(http_stop))
            .await
            .context("the HTTP server failed")
    }));

    tracing::info!(%grpc_addr, %http_addr, data_dir = %config.data_dir.display(), tls = options.tls.is_some(), max_rps = limit.max_rps, max_burst = limit.max_burst, dashboard = options.dashboard.describe(), max_connections = conn.max_connections, max_jobs = config.limits.max_jobs, "coordinator serving");
    Ok(Running {
        core,
        grpc_addr,
        http_addr,
        stop,
        tasks,
    })
}

/// Serve until SIGINT or SIGTERM.
pub async fn serve(
    config: Config,
    grpc_addr: SocketAddr,
    http_addr: SocketAddr,
    auth: RequireToken,
    options: ServeOptions,
) -> anyhow::Result<()> {
    let scheme = if options.tls.is_some() {
        "https"
    } else {
        "http"
    };
    let running = start_with(config, grpc_addr, http_addr, auth, options).await?;
    println!(
        "coordinator: gRPC on {scheme}://{}, dashboard on http://{}/ (metrics on /metrics)",
        running.grpc_addr, running.http_addr
    );
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r.context("waiting for SIGINT")?,
        _ = term.recv() => {}
    }
    tracing::info!("shutting down");
    running.shutdown().await
}
