//! The accept loop: every TCP connection served by hyper's HTTP/1 with a deadline for its
//! request headers, a cap on connections per IP address (counted for as long as the socket
//! lives, a WebSocket's included), and a bounded kernel send buffer, so that what the server
//! queues for a peer that reads slowly is bounded in bytes. On `stop`, accepting ends and every
//! HTTP connection is shut down gracefully; upgraded WebSockets are the sessions' to close.

use std::collections::HashMap;
use std::io;
use std::net::IpAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::config::Connections;
use crate::metrics::{Metrics, Refusal};

/// Serves `app` on `listener` until `stop` is cancelled, then waits for its HTTP connections
/// to finish.
///
/// # Errors
/// Never after it starts: a failed accept (out of file descriptors, say) is logged and retried
/// after a pause, as a server that runs all day must.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: Connections,
    metrics: Metrics,
    stop: CancellationToken,
) -> io::Result<()> {
    let peers = Arc::new(Peers::default());
    let connections = TaskTracker::new();
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout);
    loop {
        let (stream, peer) = tokio::select! {
            () = stop.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(err) => {
                    tracing::warn!(cause = %err, "cannot accept a connection; retrying");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
        };
        let Some(slot) = peers.admit(peer.ip(), limits.max_per_ip) else {
            metrics.refused(Refusal::PerIp);
            tracing::info!(%peer, max = limits.max_per_ip, "too many connections from one address");
            continue;
        };
        if let Err(err) = configure(&stream, limits.send_buffer_bytes) {
            tracing::warn!(%peer, cause = %err, "cannot set the connection's socket options");
        }
        let io = TokioIo::new(Counted {
            stream,
            _slot: slot,
        });
        let service = TowerToHyperService::new(app.clone());
        let conn = http.serve_connection(io, service).with_upgrades();
        let stop = stop.clone();
        connections.spawn(async move {
            tokio::pin!(conn);
            let served = tokio::select! {
                served = conn.as_mut() => served,
                () = stop.cancelled() => {
                    conn.as_mut().graceful_shutdown();
                    conn.await
                }
            };
            if let Err(err) = served {
                tracing::debug!(%peer, cause = %err, "connection ended with an error");
            }
        });
    }
    connections.close();
    connections.wait().await;
    Ok(())
}

/// No Nagle delay (a rendered frame goes out as it is written), and a send buffer of
/// `send_buffer` bytes instead of the kernel's autotuned megabytes.
fn configure(stream: &TcpStream, send_buffer: usize) -> io::Result<()> {
    stream.set_nodelay(true)?;
    socket2::SockRef::from(stream).set_send_buffer_size(send_buffer)
}

/// Open connections per IP address.
#[derive(Debug, Default)]
struct Peers(Mutex<HashMap<IpAddr, usize>>);

impl Peers {
    /// A slot for one more connection from `ip`, or `None` when it has `max` already.
    fn admit(self: &Arc<Self>, ip: IpAddr, max: usize) -> Option<PeerSlot> {
        let mut open = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        let count = open.entry(ip).or_default();
        if *count >= max {
            return None;
        }
        *count += 1;
        Some(PeerSlot {
            peers: Arc::clone(self),
            ip,
        })
    }

    #[cfg(test)]
    fn count(&self, ip: IpAddr) -> usize {
        let open = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        open.get(&ip).copied().unwrap_or(0)
    }
}

/// One open connection of an address; given back when dropped.
#[derive(Debug)]
struct PeerSlot {
    peers: Arc<Peers>,
    ip: IpAddr,
}

impl Drop for PeerSlot {
    fn drop(&mut self) {
        let mut open = self.peers.0.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(count) = open.get_mut(&self.ip) {
            *count -= 1;
            if *count == 0 {
                open.remove(&self.ip);
            }
        }
    }
}

/// A socket that holds its address's slot for as long as it lives: through the HTTP request
/// and, after an upgrade, the WebSocket.
#[derive(Debug)]
struct Counted {
    stream: TcpStream,
    _slot: PeerSlot,
}

impl AsyncRead for Counted {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for Counted {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_address_gets_its_cap_of_slots_and_each_comes_back_when_dropped() {
        let peers = Arc::new(Peers::default());
        let ip: IpAddr = [127, 0, 0, 1].into();
        let other: IpAddr = [10, 0, 0, 7].into();
        let held: Vec<PeerSlot> = (0..3).map(|_| peers.admit(ip, 3).expect("room")).collect();
        assert!(peers.admit(ip, 3).is_none(), "the fourth is over the cap");
        let elsewhere = peers
            .admit(other, 3)
            .expect("another address has its own cap");
        assert_eq!(peers.count(ip), 3);
        drop(held);
        assert_eq!(peers.count(ip), 0);
        assert!(peers.admit(ip, 3).is_some());
        drop(elsewhere);
        assert_eq!(peers.count(other), 0);
    }
}
