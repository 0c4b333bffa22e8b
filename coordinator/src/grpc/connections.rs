//! The gRPC server's connections: an accept loop that holds at most `max_connections` at once (one more is
//! closed as soon as it is accepted) and gives each connection a handshake deadline (a connection that has
//! not sent the first bytes of a handshake, the 24-byte HTTP/2 preface or a TLS ClientHello, within
//! `handshake_timeout` of being accepted is closed). Once a connection is under way, HTTP/2 keep-alive pings
//! (the server's settings, [`ConnectionLimits`]) close one whose peer stopped answering.

use crate::state::refusals::{Reason, Refusals};
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Sleep;
use tokio_stream::Stream;
use tonic::transport::server::{Connected, TcpConnectInfo};

/// Bytes a client must have sent by the handshake deadline: the HTTP/2 client preface (a TLS ClientHello is
/// longer).
pub const HANDSHAKE_BYTES: usize = 24;

/// The server's connection settings (`coordinator serve --max-connections`, `--handshake-timeout`, ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConnectionLimits {
    pub max_connections: usize,
    pub handshake_timeout: Duration,
    /// HTTP/2 PING interval, and how long an unanswered one may wait before the connection is closed.
    pub keepalive_interval: Duration,
    pub keepalive_timeout: Duration,
    /// Concurrent HTTP/2 streams (calls) per connection.
    pub max_streams: u32,
    /// Longest a call may take (an exchange waits up to its job's `exchange_timeout_s`, at most an hour).
    pub request_timeout: Duration,
}

impl Default for ConnectionLimits {
    fn default() -> ConnectionLimits {
        ConnectionLimits {
            max_connections: 1024,
            handshake_timeout: Duration::from_secs(10),
            keepalive_interval: Duration::from_secs(30),
            keepalive_timeout: Duration::from_secs(20),
            max_streams: 256,
            request_timeout: Duration::from_secs(2 * 3600),
        }
    }
}

/// The connections the accept loop holds now.
#[derive(Clone, Default)]
pub struct OpenConnections(Arc<AtomicUsize>);

impl OpenConnections {
    pub fn count(&self) -> usize {
        self.0.load(Ordering::Relaxed)
    }
}

/// One held connection's place; released when the connection is dropped.
struct Slot(Arc<AtomicUsize>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The accept loop, as the stream of connections tonic serves.
pub struct Incoming {
    listener: TcpListener,
    limits: ConnectionLimits,
    open: OpenConnections,
    refusals: Arc<Refusals>,
}

impl Incoming {
    pub fn new(
        listener: TcpListener,
        limits: ConnectionLimits,
        open: OpenConnections,
        refusals: Arc<Refusals>,
    ) -> Incoming {
        Incoming {
            listener,
            limits,
            open,
            refusals,
        }
    }
}

impl Stream for Incoming {
    type Item = io::Result<Guarded>;

    fn poll_next(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        let this = self.get_mut();
        loop {
            let (stream, peer) = match this.listener.poll_accept(cx) {
                Poll::Pending => return Poll::Pending,
                // Out of descriptors and the like: tonic logs it and polls again.
                Poll::Ready(Err(e)) => return Poll::Ready(Some(Err(e))),
                Poll::Ready(Ok(x)) => x,
            };
            let held = this.open.0.fetch_add(1, Ordering::Relaxed);
            let slot = Slot(this.open.0.clone());
            if held >= this.limits.max_connections {
                this.refusals.refuse(
                    Reason::ConnectionLimit,
                    "too many open connections",
                    Some(peer.ip()),
                    Instant::now(),
                );
                // Dropping both closes the socket and frees the slot.
                drop(stream);
                drop(slot);
                continue;
            }
            // Small messages (heartbeats) go out at once.
            let _ = stream.set_nodelay(true);
            return Poll::Ready(Some(Ok(Guarded {
                io: stream,
                peer,
                _slot: slot,
                deadline: Some(Box::pin(tokio::time::sleep(this.limits.handshake_timeout))),
                received: 0,
                refusals: this.refusals.clone(),
            })));
        }
    }
}

/// An accepted connection: the socket, its place in the cap, and its handshake deadline until the first
/// [`HANDSHAKE_BYTES`] have arrived.
pub struct Guarded {
    io: TcpStream,
    peer: SocketAddr,
    _slot: Slot,
    deadline: Option<Pin<Box<Sleep>>>,
    received: usize,
    refusals: Arc<Refusals>,
}

impl Connected for Guarded {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> TcpConnectInfo {
        self.io.connect_info()
    }
}

impl AsyncRead for Guarded {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        let r = Pin::new(&mut this.io).poll_read(cx, buf);
        if let Poll::Ready(Ok(())) = r {
            this.received += buf.filled().len() - before;
            if this.received >= HANDSHAKE_BYTES {
                this.deadline = None;
            }
            return r;
        }
        if let (Poll::Pending, Some(deadline)) = (&r, this.deadline.as_mut()) {
            if deadline.as_mut().poll(cx).is_ready() {
                this.deadline = None;
                this.refusals.refuse(
                    Reason::HandshakeTimeout,
                    "no handshake in time",
                    Some(this.peer.ip()),
                    Instant::now(),
                );
                return Poll::Ready(Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "no handshake within the handshake timeout",
                )));
            }
        }
        r
    }
}

impl AsyncWrite for Guarded {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_stream::StreamExt;

    async fn listener() -> (TcpListener, SocketAddr) {
        let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let a = l.local_addr().unwrap();
        (l, a)
    }

    #[tokio::test]
    async fn connections_beyond_the_cap_are_closed_and_silent_ones_time_out() {
        let (l, addr) = listener().await;
        let limits = ConnectionLimits {
            max_connections: 2,
            handshake_timeout: Duration::from_millis(300),
            ..ConnectionLimits::default()
        };
        let open = OpenConnections::default();
        let refusals = Arc::new(Refusals::default());
        let mut incoming = Incoming::new(l, limits, open.clone(), refusals.clone());
        let mut clients = Vec::new();
        for _ in 0..3 {
            clients.push(TcpStream::connect(addr).await.unwrap());
        }
        let mut a = incoming.next().await.unwrap().unwrap();
        let mut b = incoming.next().await.unwrap().unwrap();
        assert_eq!(open.count(), 2);
        // The third was accepted and closed: its client reads the end of the stream.
        let accept_more = tokio::time::timeout(Duration::from_millis(200), incoming.next()).await;
        assert!(accept_more.is_err(), "a third connection was handed out");
        let mut buf = [0u8; 8];
        let n = tokio::time::timeout(Duration::from_secs(2), clients[2].read(&mut buf))
            .await
            .unwrap()
            .unwrap_or(0);
        assert_eq!(n, 0);
        assert_eq!(refusals.count(Reason::ConnectionLimit), 1);
        // A client that sends its preface keeps its connection past the deadline; a silent one does not.
        clients[0]
            .write_all(&[b'P'; HANDSHAKE_BYTES])
            .await
            .unwrap();
        let mut got = vec![0u8; HANDSHAKE_BYTES];
        a.read_exact(&mut got).await.unwrap();
        tokio::time::sleep(Duration::from_millis(400)).await;
        let silent = b.read(&mut buf).await.unwrap_err();
        assert_eq!(silent.kind(), io::ErrorKind::TimedOut);
        assert_eq!(refusals.count(Reason::HandshakeTimeout), 1);
        clients[0].write_all(b"more").await.unwrap();
        assert_eq!(a.read(&mut buf).await.unwrap(), 4);
        // Closed connections free their places.
        drop(b);
        assert_eq!(open.count(), 1);
        drop(a);
        assert_eq!(open.count(), 0);
    }
}
