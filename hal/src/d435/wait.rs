//! Bounded wait for a V4L2 node to have a filled buffer: `poll(2)` on its descriptor (the
//! kernel's videobuf2 signals `POLLIN` when a capture buffer is done and `POLLERR` when the
//! queue cannot deliver one — streaming off, device unplugged). The thread sleeps in the kernel
//! until the frame arrives instead of polling the buffers' flags on a timer.

use nix::errno::Errno;
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use std::os::fd::AsFd;
use std::time::{Duration, Instant};

/// Why [`wait_readable`] returned without data.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum WaitError {
    /// `POLLERR`, `POLLHUP` or `POLLNVAL`: no frame will come on this descriptor.
    #[error("descriptor reports {0}")]
    Hangup(String),
    #[error("poll: {0}")]
    Poll(Errno),
}

/// Waits until `fd` is readable (`Ok(true)`) or `timeout` has passed (`Ok(false)`); an
/// interrupted `poll` (EINTR) waits again for the time left. Timeouts are rounded up to whole
/// milliseconds (poll's unit), so the wait never ends before `timeout`.
pub fn wait_readable(fd: impl AsFd, timeout: Duration) -> Result<bool, WaitError> {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let ms = left.as_nanos().div_ceil(1_000_000).min(i32::MAX as u128) as i32;
        let mut fds = [PollFd::new(fd.as_fd(), PollFlags::POLLIN)];
        let t = PollTimeout::try_from(ms).unwrap_or(PollTimeout::MAX);
        match poll(&mut fds, t) {
            Ok(0) if Instant::now() >= deadline => return Ok(false),
            Ok(0) => continue,
            Ok(_) => {
                let ev = fds[0].revents().unwrap_or(PollFlags::empty());
                let bad = PollFlags::POLLERR | PollFlags::POLLHUP | PollFlags::POLLNVAL;
                if ev.intersects(bad) {
                    return Err(WaitError::Hangup(format!("{:?}", ev & bad)));
                }
                if ev.contains(PollFlags::POLLIN) {
                    return Ok(true);
                }
                if Instant::now() >= deadline {
                    return Ok(false);
                }
            }
            Err(Errno::EINTR) => continue,
            Err(e) => return Err(WaitError::Poll(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::os::unix::net::UnixStream;

    #[test]
    fn nothing_to_read_times_out_no_earlier_than_asked() {
        let (a, _b) = UnixStream::pair().unwrap();
        let t0 = Instant::now();
        assert_eq!(wait_readable(&a, Duration::from_millis(30)), Ok(false));
        let waited = t0.elapsed();
        assert!(waited >= Duration::from_millis(30), "{waited:?}");
        assert!(
            waited < Duration::from_secs(5),
            "did not return: {waited:?}"
        );
    }

    #[test]
    fn data_arriving_during_the_wait_ends_it() {
        let (a, mut b) = UnixStream::pair().unwrap();
        let writer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            b.write_all(&[1]).unwrap();
            b
        });
        assert_eq!(wait_readable(&a, Duration::from_secs(10)), Ok(true));
        let _b = writer.join().unwrap();
        // still readable (nothing consumed): returns at once
        assert_eq!(wait_readable(&a, Duration::ZERO), Ok(true));
    }

    #[test]
    fn a_closed_peer_is_an_error_not_a_frame() {
        let (a, b) = UnixStream::pair().unwrap();
        drop(b);
        assert!(matches!(
            wait_readable(&a, Duration::from_secs(10)),
            Err(WaitError::Hangup(_))
        ));
    }
}
