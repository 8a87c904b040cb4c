//! A network outage between the simulation and fleetd, in simulated time.
//!
//! With `--outage-at-h H --outage-h D` every bike and rider (and the
//! operator driving the clock) talks to fleetd through this loopback TCP
//! relay. While the simulated clock is inside the outage the relay is down:
//! it refuses every connection (accepts and closes it at once) and cuts the
//! open ones, so the clients see the real errors of an unreachable server
//! (connection closed, reset) and their real retry paths run. fleetd itself
//! keeps running and sees nothing: to it the fleet simply went quiet.
//!
//! Whether a byte may pass is decided by a flag the event loop sets before
//! it sends the event's requests; the relay checks it before forwarding every
//! chunk, so the outage begins and ends at exact simulated times.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};

/// The relay.
#[derive(Debug, Clone)]
pub struct Proxy {
    /// Where clients connect.
    pub addr: SocketAddr,
    down: Arc<AtomicBool>,
    task: Arc<tokio::task::JoinHandle<()>>,
}

impl Proxy {
    /// Relay loopback connections to `upstream` (starts up).
    pub async fn start(upstream: SocketAddr) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let down = Arc::new(AtomicBool::new(false));
        let flag = down.clone();
        let task = tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                if flag.load(Ordering::SeqCst) {
                    drop(client);
                    continue;
                }
                let flag = flag.clone();
                tokio::spawn(async move {
                    if let Ok(server) = TcpStream::connect(upstream).await {
                        relay(client, server, flag).await;
                    }
                });
            }
        });
        Ok(Self {
            addr,
            down,
            task: Arc::new(task),
        })
    }

    /// Take the link down (`true`) or bring it back.
    pub fn set_down(&self, down: bool) {
        self.down.store(down, Ordering::SeqCst);
    }

    /// The base URL clients use.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        if Arc::strong_count(&self.task) == 1 {
            self.task.abort();
        }
    }
}

/// Copy both ways until either side closes or the link goes down.
async fn relay(client: TcpStream, server: TcpStream, down: Arc<AtomicBool>) {
    let _ = client.set_nodelay(true);
    let _ = server.set_nodelay(true);
    let (cr, cw) = client.into_split();
    let (sr, sw) = server.into_split();
    let up = pump(cr, sw, down.clone());
    let back = pump(sr, cw, down);
    // Either direction ending ends the connection: both halves are dropped.
    tokio::select! {
        _ = up => {}
        _ = back => {}
    }
}

/// Copy one direction until its reader closes, a write fails or the link goes down.
async fn pump(mut from: OwnedReadHalf, mut to: OwnedWriteHalf, down: Arc<AtomicBool>) {
    let mut buf = vec![0u8; 16 * 1024];
    loop {
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        if down.load(Ordering::SeqCst) || to.write_all(&buf[..n]).await.is_err() {
            return;
        }
    }
}
