//! A TCP relay that delays the bytes of every connection by a fixed one-way delay in each
//! direction: a stand-in for a long network link where the kernel has no netem qdisc.
//!
//! The relay listens on one address and, for each connection it accepts, opens one to the
//! target. Each direction has a reader that timestamps every chunk as it is read and a writer
//! that releases the chunk at read time + delay, in order. The reader never waits for the
//! writer, so a chunk is held for the delay and no longer (no head-of-line latency beyond it),
//! and the relay puts no cap on throughput: what it holds is unbounded. End of stream travels
//! with the same delay (the writer half-closes its side when it gets there); an error on
//! either side closes the connection's both directions.

use std::net::SocketAddr;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::{JoinHandle, JoinSet};
use tokio::time::Instant;

/// Largest chunk read in one go.
const CHUNK: usize = 64 << 10;

/// A running relay; it stops (and drops every connection it carries) when dropped.
pub struct Relay {
    local: SocketAddr,
    delay: Duration,
    task: JoinHandle<()>,
}

impl Relay {
    /// Listens on `listen` (port 0 picks a free one) and forwards every connection to
    /// `target`, each byte `one_way` later than it arrived, in both directions. Must be called
    /// inside a tokio runtime, which then runs the relay.
    pub async fn start(
        listen: SocketAddr,
        target: SocketAddr,
        one_way: Duration,
    ) -> std::io::Result<Relay> {
        let listener = TcpListener::bind(listen).await?;
        let local = listener.local_addr()?;
        let task = tokio::spawn(accept_loop(listener, target, one_way));
        Ok(Relay {
            local,
            delay: one_way,
            task,
        })
    }

    /// The address the relay listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// The one-way delay it adds.
    pub fn delay(&self) -> Duration {
        self.delay
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Accepts until aborted; the connections live in a [`JoinSet`] so they end with the loop.
async fn accept_loop(listener: TcpListener, target: SocketAddr, one_way: Duration) {
    let mut connections = JoinSet::new();
    loop {
        tokio::select! {
            accepted = listener.accept() => {
                let Ok((inbound, _)) = accepted else { continue };
                connections.spawn(carry(inbound, target, one_way));
            }
            // Reap finished connections so the set does not grow with the run.
            Some(_) = connections.join_next(), if !connections.is_empty() => {}
        }
    }
}

/// Connects to `target` and runs both directions of one relayed connection until both end
/// (or one fails).
async fn carry(inbound: TcpStream, target: SocketAddr, one_way: Duration) {
    let Ok(outbound) = TcpStream::connect(target).await else {
        return;
    };
    let _ = inbound.set_nodelay(true);
    let _ = outbound.set_nodelay(true);
    let (in_read, in_write) = inbound.into_split();
    let (out_read, out_write) = outbound.into_split();
    let mut directions = JoinSet::new();
    directions.spawn(delayed_copy(in_read, out_write, one_way));
    directions.spawn(delayed_copy(out_read, in_write, one_way));
    while let Some(done) = directions.join_next().await {
        if !matches!(done, Ok(Ok(()))) {
            // One side failed: dropping the set drops the other direction and both sockets.
            return;
        }
    }
}

/// One direction: reads chunks from `from`, stamps them, and writes each to `to` at its
/// stamp + `one_way`. An empty chunk marks end of stream and half-closes `to`.
async fn delayed_copy(
    mut from: OwnedReadHalf,
    mut to: OwnedWriteHalf,
    one_way: Duration,
) -> std::io::Result<()> {
    let (tx, mut rx) = mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let writer = async move {
        while let Some((due, chunk)) = rx.recv().await {
            tokio::time::sleep_until(due).await;
            if chunk.is_empty() {
                return to.shutdown().await;
            }
            to.write_all(&chunk).await?;
        }
        Ok(())
    };
    let reader = async move {
        let mut buf = vec![0u8; CHUNK];
        loop {
            let n = from.read(&mut buf).await?;
            let due = Instant::now() + one_way;
            // The writer has gone only after a write error, which it reports itself.
            if tx.send((due, buf[..n].to_vec())).is_err() || n == 0 {
                return Ok::<(), std::io::Error>(());
            }
        }
    };
    let (read, write) = tokio::join!(reader, writer);
    read.and(write)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DELAY: Duration = Duration::from_millis(40);

    /// An echo server on loopback and a relay in front of it.
    async fn echo_behind_relay() -> (Relay, JoinHandle<()>) {
        let server = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let target = server.local_addr().expect("address");
        let echo = tokio::spawn(async move {
            while let Ok((mut s, _)) = server.accept().await {
                tokio::spawn(async move {
                    let (mut r, mut w) = s.split();
                    let _ = tokio::io::copy(&mut r, &mut w).await;
                });
            }
        });
        let listen = "127.0.0.1:0".parse().expect("address");
        let relay = Relay::start(listen, target, DELAY).await.expect("relay");
        (relay, echo)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_round_trip_takes_twice_the_delay_and_not_much_more() {
        let (relay, _echo) = echo_behind_relay().await;
        let mut s = TcpStream::connect(relay.local_addr())
            .await
            .expect("connect");
        s.set_nodelay(true).expect("nodelay");
        let mut rtts = Vec::new();
        for i in 0..5u8 {
            let t = Instant::now();
            s.write_all(&[i; 16]).await.expect("write");
            let mut back = [0u8; 16];
            s.read_exact(&mut back).await.expect("read");
            rtts.push(t.elapsed());
            assert_eq!(back, [i; 16]);
        }
        let fastest = rtts.iter().min().copied().expect("five round trips");
        assert!(rtts.iter().all(|&r| r >= 2 * DELAY), "{rtts:?}");
        // Generous for a loaded machine, but far below what queueing behind the delay of
        // earlier chunks would add.
        assert!(fastest < 2 * DELAY + Duration::from_millis(60), "{rtts:?}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn chunks_sent_in_a_row_are_each_delayed_once_not_cumulatively() {
        let (relay, _echo) = echo_behind_relay().await;
        let s = TcpStream::connect(relay.local_addr())
            .await
            .expect("connect");
        s.set_nodelay(true).expect("nodelay");
        let (mut r, mut w) = s.into_split();
        // Ten chunks 10 ms apart: 100 ms of sending, each back about 2 × DELAY after it left.
        let started = Instant::now();
        let sender = tokio::spawn(async move {
            for i in 0..10u8 {
                w.write_all(&[i; 8]).await.expect("write");
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            w
        });
        let mut back = [0u8; 80];
        r.read_exact(&mut back).await.expect("read");
        let total = started.elapsed();
        let _w = sender.await.expect("sender");
        let expected: Vec<u8> = (0..10u8).flat_map(|i| [i; 8]).collect();
        assert_eq!(back.to_vec(), expected);
        assert!(total >= Duration::from_millis(90) + 2 * DELAY, "{total:?}");
        assert!(
            total < Duration::from_millis(100) + 2 * DELAY + Duration::from_millis(80),
            "{total:?}"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn bytes_arrive_intact_and_in_order_and_end_of_stream_is_relayed() {
        let (relay, _echo) = echo_behind_relay().await;
        let s = TcpStream::connect(relay.local_addr())
            .await
            .expect("connect");
        let (mut r, mut w) = s.into_split();
        let payload: Vec<u8> = (0..3_000_000u32).map(|i| (i * 31 % 251) as u8).collect();
        let sent = payload.clone();
        let sender = tokio::spawn(async move {
            for piece in sent.chunks(10_007) {
                w.write_all(piece).await.expect("write");
            }
            w.shutdown().await.expect("shutdown");
        });
        let mut back = Vec::new();
        r.read_to_end(&mut back)
            .await
            .expect("read to the relayed end of stream");
        sender.await.expect("sender");
        assert_eq!(back.len(), payload.len());
        assert!(back == payload, "the bytes came back changed or reordered");
    }
}
