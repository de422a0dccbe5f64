//! One-shot, blocking Listen Node / Modbus exchanges for field diagnostics (`phenotool tm`).
//! Same codecs as [`super::Tm5Driver`]; never used on the control thread.

use super::listen_node::{self as ln, FrameDecoder, LnError, TmsctReply};
use super::registers::{self as reg, StatusBlock};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

/// Errors of a one-shot exchange.
#[derive(Debug, thiserror::Error)]
pub enum OneShotError {
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    #[error("protocol: {0}")]
    Protocol(#[from] LnError),
    #[error("CPERR {0:?}")]
    CpErr(ln::CpErr),
    #[error("no reply within the timeout")]
    Timeout,
    #[error("modbus: {0}")]
    Modbus(String),
    #[error("modbus exception {0}")]
    Exception(String),
}

/// Reads frames until `accept` returns `Some`, or the deadline passes.
fn read_until<T>(
    s: &mut TcpStream,
    timeout: Duration,
    mut accept: impl FnMut(&ln::LnFrame) -> Result<Option<T>, OneShotError>,
) -> Result<T, OneShotError> {
    let end = Instant::now() + timeout;
    let mut dec = FrameDecoder::new();
    let mut buf = [0u8; 512];
    loop {
        let left = end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(OneShotError::Timeout);
        }
        s.set_read_timeout(Some(left))?;
        let n = match s.read(&mut buf) {
            Ok(0) => return Err(std::io::Error::from(std::io::ErrorKind::UnexpectedEof).into()),
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Err(OneShotError::Timeout)
            }
            Err(e) => return Err(e.into()),
        };
        for b in &buf[..n] {
            if let Some(f) = dec.push(*b) {
                if let Some(v) = accept(&f?)? {
                    return Ok(v);
                }
            }
        }
    }
}

fn connect(addr: SocketAddr, timeout: Duration) -> Result<TcpStream, OneShotError> {
    let s = TcpStream::connect_timeout(&addr, timeout)?;
    s.set_write_timeout(Some(timeout))?;
    let _ = s.set_nodelay(true);
    Ok(s)
}

fn cperr(f: &ln::LnFrame) -> Result<(), OneShotError> {
    if f.header.as_str() == "CPERR" {
        return Err(OneShotError::CpErr(ln::parse_cperr(&f.data)?));
    }
    Ok(())
}

/// Sends one `TMSCT` script (id "1") and waits for its reply.
pub fn send_script(
    addr: SocketAddr,
    script: &str,
    timeout: Duration,
) -> Result<TmsctReply, OneShotError> {
    let mut s = connect(addr, timeout)?;
    let mut f = ln::FrameBuf::new();
    ln::encode_tmsct("1", script, &mut f)?;
    s.write_all(&f)?;
    read_until(&mut s, timeout, |fr| {
        cperr(fr)?;
        if fr.header.as_str() == "TMSCT" {
            let r = ln::parse_tmsct_reply(&fr.data)?;
            if r.id.as_str() == "1" {
                return Ok(Some(r));
            }
        }
        Ok(None)
    })
}

/// Asks `TMSTA 00` (is the flow in the Listen Node?).
pub fn query_listen_node(
    addr: SocketAddr,
    timeout: Duration,
) -> Result<ln::TmstaReply, OneShotError> {
    let mut s = connect(addr, timeout)?;
    let mut f = ln::FrameBuf::new();
    ln::encode_tmsta_query(&mut f)?;
    s.write_all(&f)?;
    read_until(&mut s, timeout, |fr| {
        cperr(fr)?;
        if fr.header.as_str() == "TMSTA" {
            let r = ln::parse_tmsta(&fr.data)?;
            if matches!(r, ln::TmstaReply::InListenNode { .. }) {
                return Ok(Some(r));
            }
        }
        Ok(None)
    })
}

/// Reads the status block (7001..=7036) and discrete inputs 7201/7202 once.
pub fn read_status(
    addr: SocketAddr,
    unit: u8,
    timeout: Duration,
) -> Result<(StatusBlock, [bool; 2]), OneShotError> {
    use tokio_modbus::client::Reader;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let to = |e: tokio::time::error::Elapsed| -> OneShotError {
            let _ = e;
            OneShotError::Timeout
        };
        let mut ctx = tokio::time::timeout(
            timeout,
            tokio_modbus::client::tcp::connect_slave(addr, tokio_modbus::Slave(unit)),
        )
        .await
        .map_err(to)??;
        let regs = tokio::time::timeout(
            timeout,
            ctx.read_input_registers(reg::STATUS_BASE, reg::STATUS_LEN),
        )
        .await
        .map_err(to)?
        .map_err(|e| OneShotError::Modbus(e.to_string()))?
        .map_err(|e| OneShotError::Exception(format!("{e:?}")))?;
        let block =
            StatusBlock::from_registers(&regs).map_err(|e| OneShotError::Modbus(e.to_string()))?;
        let di = tokio::time::timeout(
            timeout,
            ctx.read_discrete_inputs(reg::DI_ERROR, reg::DI_LEN),
        )
        .await
        .map_err(to)?
        .map_err(|e| OneShotError::Modbus(e.to_string()))?
        .map_err(|e| OneShotError::Exception(format!("{e:?}")))?;
        if di.len() < 2 {
            return Err(OneShotError::Modbus(format!(
                "{} discrete inputs, expected 2",
                di.len()
            )));
        }
        Ok((block, [di[0], di[1]]))
    })
}
