//! `coordinator serve`: the gRPC services (job, worker, reflection), the HTTP endpoints and the scheduler's
//! clock over one shared [`Coordinator`], until SIGINT or SIGTERM. gRPC is served over TLS when a certificate
//! and key are given, and every connection's request rate is limited (a token bucket per connection).

use crate::dashboard::gallery_store::SampleBudget;
use crate::dashboard::Dashboard;
use crate::grpc::auth::RequireToken;
use crate::grpc::job_service::JobApi;
use crate::grpc::rate_limit::{PerConnectionLimit, RateLimit};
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
                    if let Err(e) = clock_core.tick(Instant::now()) {
                        tracing::error!(error = %e, "scheduler tick failed");
                    }
                }
                _ = clock_stop.wait_for(|s| *s) => return Ok(()),
            }
        }
    }));

    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .context("building the reflection service")?;
    let jobs = pb::job_service_server::JobServiceServer::new(JobApi::new(core.clone()))
        .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(pb::MAX_MESSAGE_BYTES);
    let workers = pb::worker_service_server::WorkerServiceServer::new(WorkerApi::new(core.clone()))
        .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(pb::MAX_MESSAGE_BYTES);
    if !auth.enabled() {
        tracing::warn!("authentication is off (--no-auth): anyone who reaches {grpc_addr} can submit jobs and register workers");
    }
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
    // Every service, reflection included, behind the per-connection rate limit (first, so that a flood of
    // unauthenticated calls is cut off as cheaply as any other) and then the bearer-token check.
    let grpc = builder
        .initial_stream_window_size(STREAM_WINDOW)
        .initial_connection_window_size(CONNECTION_WINDOW)
        .max_frame_size(MAX_FRAME)
        .layer(tonic::service::InterceptorLayer::new(
            PerConnectionLimit::new(limit),
        ))
        .layer(tonic::service::InterceptorLayer::new(auth))
        .add_service(reflection)
        .add_service(jobs)
        .add_service(workers);
    let incoming =
        tonic::transport::server::TcpIncoming::from(grpc_listener).with_nodelay(Some(true));
    core.set_grpc_serving(true);
    let grpc_stop = stop_rx.clone();
    let grpc_core = core.clone();
    tasks.push(tokio::spawn(async move {
        let r = grpc
            .serve_with_incoming_shutdown(incoming, stopped(grpc_stop))
            .await;
        grpc_core.set_grpc_serving(false);
        r.context("the gRPC server failed")
    }));

    let (dashboard, dashboard_feed) =
        Dashboard::start(core.clone(), stop_rx.clone(), options.samples)?;
    tasks.push(dashboard_feed);
    let app = http::router(core.clone(), &dashboard);
    let http_stop = stop_rx.clone();
    tasks.push(tokio::spawn(async move {
        axum::serve(http_listener, app)
            .with_graceful_shutdown(stopped(http_stop))
            .await
            .context("the HTTP server failed")
    }));

    tracing::info!(%grpc_addr, %http_addr, data_dir = %config.data_dir.display(), tls = options.tls.is_some(), max_rps = limit.max_rps, max_burst = limit.max_burst, "coordinator serving");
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
