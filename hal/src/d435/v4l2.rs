//! The D435's streams through Video4Linux2 (the kernel's `uvcvideo` driver exposes the depth
//! stream as `Z16 ` and the colour stream as `YUYV` on their own `/dev/video*` nodes; no camera
//! SDK needed). Frames are dequeued from memory-mapped buffers; the wait for a filled buffer is
//! `poll(2)` on the node with the timeout ([`super::wait`]).

use super::wait::wait_readable;
use super::{FrameStream, StreamError};
use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::Device;
use std::path::Path;
use std::time::Duration;

/// One capture stream of a V4L2 device.
pub struct V4l2Stream {
    stream: ReadStream,
    describe: String,
    bytes: usize,
}

impl V4l2Stream {
    /// Opens `path` with `fourcc` at `width` x `height` and `fps`; refuses a device that
    /// negotiates another format or size (the conversion is built for that one).
    pub fn open(
        path: &Path,
        fourcc: [u8; 4],
        width: u32,
        height: u32,
        fps: u32,
    ) -> Result<V4l2Stream, StreamError> {
        let describe = format!(
            "{} ({} {width}x{height})",
            path.display(),
            String::from_utf8_lossy(&fourcc)
        );
        let open_err =
            |what: &str, e: std::io::Error| StreamError::Open(format!("{describe}: {what}: {e}"));
        let dev = Device::open(path).map_err(|e| open_err("open", e))?;
        let cap = dev
            .video_capture(PixFormat::new(
                width,
                height,
                PixelFormat::from_fourcc(fourcc),
            ))
            .map_err(|e| open_err("set format", e))?;
        let f = cap.format();
        if f.pixel_format() != PixelFormat::from_fourcc(fourcc)
            || f.width() != width
            || f.height() != height
        {
            return Err(StreamError::Open(format!(
                "{describe}: the device offers {:?} {}x{} instead",
                String::from_utf8_lossy(&f.pixel_format().as_fourcc()),
                f.width(),
                f.height()
            )));
        }
        let bytes = f.size_image() as usize;
        if fps > 0 {
            // best effort: a device that keeps its own rate still streams
            let _ = cap.set_frame_interval(linuxvideo::Fract::new(1, fps));
        }
        let stream = cap.into_stream().map_err(|e| open_err("start stream", e))?;
        Ok(V4l2Stream {
            stream,
            describe,
            bytes,
        })
    }
}

impl FrameStream for V4l2Stream {
    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn frame_bytes(&self) -> usize {
        self.bytes
    }

    fn next(&mut self, timeout: Duration, out: &mut [u8]) -> Result<(), StreamError> {
        match wait_readable(&self.stream, timeout) {
            Ok(true) => {}
            Ok(false) => return Err(StreamError::Timeout),
            Err(e) => return Err(StreamError::Closed(format!("{}: {e}", self.describe))),
        }
        let mut corrupt = false;
        self.stream
            .dequeue(|buf| {
                corrupt = buf.is_error() || buf.len() < out.len();
                if !corrupt {
                    out.copy_from_slice(&buf[..out.len()]);
                }
                Ok(())
            })
            .map_err(|e| StreamError::Closed(format!("{}: {e}", self.describe)))?;
        if corrupt {
            return Err(StreamError::Corrupt);
        }
        Ok(())
    }
}
