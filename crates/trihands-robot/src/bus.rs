//! The `CanBus` abstraction, an in-memory bus (two connected endpoints, thread-safe) and, behind the
//! `socketcan` feature, a Linux SocketCAN backend.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use crate::error::{Result, RobotError};
use crate::protocol::CanFrame;

/// A CAN bus endpoint: send a frame, receive without blocking.
pub trait CanBus {
    /// Sends one frame.
    fn send(&mut self, frame: &CanFrame) -> Result<()>;
    /// Receives one frame if any is waiting (never blocks).
    fn try_recv(&mut self) -> Result<Option<CanFrame>>;
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        (**self).try_recv()
    }
}

/// Frames queued at one endpoint before the oldest are dropped (like a full socket buffer).
pub const IN_MEMORY_QUEUE_CAPACITY: usize = 65_536;

#[derive(Debug, Default)]
struct Queue {
    frames: VecDeque<CanFrame>,
    dropped: u64,
}

type Shared = Arc<Mutex<Queue>>;

fn lock(q: &Shared) -> Result<std::sync::MutexGuard<'_, Queue>> {
    q.lock().map_err(|_| RobotError::Bus("in-memory bus mutex poisoned".into()))
}

/// One end of an in-memory point-to-point bus; what one end sends, the other receives, in order.
#[derive(Debug, Clone)]
pub struct InMemoryEndpoint {
    inbox: Shared,
    peer_inbox: Shared,
}

/// Constructor of connected in-memory endpoints.
#[derive(Debug)]
pub struct InMemoryBus;

impl InMemoryBus {
    /// Two connected endpoints (e.g. host and simulated arm).
    pub fn pair() -> (InMemoryEndpoint, InMemoryEndpoint) {
        let a: Shared = Arc::default();
        let b: Shared = Arc::default();
        (InMemoryEndpoint { inbox: a.clone(), peer_inbox: b.clone() }, InMemoryEndpoint { inbox: b, peer_inbox: a })
    }
}

impl InMemoryEndpoint {
    /// Frames waiting at this endpoint.
    pub fn pending(&self) -> Result<usize> {
        Ok(lock(&self.inbox)?.frames.len())
    }

    /// Frames dropped at this endpoint because its queue was full.
    pub fn dropped(&self) -> Result<u64> {
        Ok(lock(&self.inbox)?.dropped)
    }
}

impl CanBus for InMemoryEndpoint {
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        let mut q = lock(&self.peer_inbox)?;
        if q.frames.len() >= IN_MEMORY_QUEUE_CAPACITY {
            q.frames.pop_front();
            q.dropped += 1;
        }
        q.frames.push_back(*frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        Ok(lock(&self.inbox)?.frames.pop_front())
    }
}

/// Wraps a bus and records every frame sent through it (for tests and the CLI's traces).
#[derive(Debug)]
pub struct RecordingBus<B> {
    inner: B,
    sent: Arc<Mutex<Vec<CanFrame>>>,
}

impl<B> RecordingBus<B> {
    /// Wraps `inner`.
    pub fn new(inner: B) -> Self {
        Self { inner, sent: Arc::default() }
    }

    /// A handle to the log of sent frames.
    pub fn log(&self) -> Arc<Mutex<Vec<CanFrame>>> {
        self.sent.clone()
    }

    /// The wrapped bus.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }
}

impl<B: CanBus> CanBus for RecordingBus<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        self.inner.send(frame)?;
        self.sent.lock().map_err(|_| RobotError::Bus("recording mutex poisoned".into()))?.push(*frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        self.inner.try_recv()
    }
}

/// Opens a SocketCAN interface as a boxed bus; an error when the crate was built without the
/// `socketcan` feature (so callers such as the CLI need no feature logic of their own).
pub fn open_socketcan(interface: &str) -> Result<Box<dyn CanBus + Send>> {
    #[cfg(feature = "socketcan")]
    {
        Ok(Box::new(socketcan_bus::SocketCanBus::open(interface)?))
    }
    #[cfg(not(feature = "socketcan"))]
    {
        Err(RobotError::Bus(format!(
            "cannot open {interface}: trihands-robot was built without the `socketcan` feature"
        )))
    }
}

/// Linux SocketCAN backend (feature `socketcan`): a non-blocking raw CAN socket on e.g. `can0`.
#[cfg(feature = "socketcan")]
pub mod socketcan_bus {
    use socketcan::{CanSocket, EmbeddedFrame, Socket, StandardId};

    use super::CanBus;
    use crate::error::{Result, RobotError};
    use crate::protocol::CanFrame;

    /// A SocketCAN interface opened non-blocking. Remote, error and extended-id frames are skipped on
    /// receive (the Piper only uses standard data frames).
    #[derive(Debug)]
    pub struct SocketCanBus {
        name: String,
        socket: CanSocket,
    }

    impl SocketCanBus {
        /// Opens the interface (it must be up at 1 Mbit/s: `ip link set can0 up type can bitrate 1000000`).
        pub fn open(interface: &str) -> Result<Self> {
            let socket = CanSocket::open(interface).map_err(|e| RobotError::Bus(format!("open {interface}: {e}")))?;
            socket.set_nonblocking(true).map_err(|e| RobotError::Bus(format!("{interface}: nonblocking: {e}")))?;
            Ok(Self { name: interface.to_owned(), socket })
        }
    }

    impl CanBus for SocketCanBus {
        fn send(&mut self, frame: &CanFrame) -> Result<()> {
            let id = StandardId::new(frame.id)
                .ok_or_else(|| RobotError::Bus(format!("{}: id 0x{:X} is not standard", self.name, frame.id)))?;
            let out = socketcan::CanFrame::new(id, frame.payload())
                .ok_or_else(|| RobotError::Bus(format!("{}: cannot build frame {frame}", self.name)))?;
            self.socket.write_frame(&out).map_err(|e| RobotError::Bus(format!("{}: write: {e}", self.name)))
        }

        fn try_recv(&mut self) -> Result<Option<CanFrame>> {
            loop {
                match self.socket.read_frame() {
                    Ok(socketcan::CanFrame::Data(f)) => {
                        let socketcan::Id::Standard(id) = f.id() else { continue };
                        return CanFrame::from_parts(u32::from(id.as_raw()), f.data()).map(Some).map_err(Into::into);
                    }
                    Ok(_) => continue,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                    Err(e) => return Err(RobotError::Bus(format!("{}: read: {e}", self.name))),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_deliver_in_order_and_bound_the_queue() {
        let (mut a, mut b) = InMemoryBus::pair();
        for i in 0..3u8 {
            a.send(&CanFrame::new(0x100 + u16::from(i), [i; 8])).expect("send");
        }
        assert_eq!(b.pending().expect("pending"), 3);
        assert_eq!(b.try_recv().expect("recv").map(|f| f.id), Some(0x100));
        assert_eq!(b.try_recv().expect("recv").map(|f| f.id), Some(0x101));
        assert_eq!(a.try_recv().expect("recv"), None);
        for _ in 0..IN_MEMORY_QUEUE_CAPACITY + 5 {
            a.send(&CanFrame::new(0x1, [0; 8])).expect("send");
        }
        assert_eq!(b.pending().expect("pending"), IN_MEMORY_QUEUE_CAPACITY);
        assert_eq!(b.dropped().expect("dropped"), 6);
    }
}
