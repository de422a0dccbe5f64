//! TM5-900 driver configuration (serde; part of the site config, e.g. `config/tm5-900.toml`).

use crate::kinematics::DeltaDh;
use std::net::SocketAddr;
use std::time::Duration;

/// Addresses, rates, timeouts and motion defaults of the TM5-900 driver.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Tm5Config {
    /// Modbus TCP server of the controller (port 502).
    pub modbus_addr: String,
    /// Modbus unit (slave) id.
    pub unit_id: u8,
    /// Status poll rate, Hz.
    pub poll_hz: f64,
    /// Listen Node server (port 5890); `None` disables motion (status only).
    pub listen_node_addr: Option<String>,
    /// TCP connect timeout, ms.
    pub connect_timeout_ms: u64,
    /// Modbus request / socket write timeout, ms.
    pub request_timeout_ms: u64,
    /// Time allowed for a TMSCT reply (and for a TMSTA reply), ms.
    pub script_reply_timeout_ms: u64,
    /// Resends of one script the controller provably did not queue (CPERR reply, or `TMSTA 01`
    /// says its tag is unknown after a lost reply); see [`super::driver`] for the policy.
    /// 0 = never resend. At most [`LISTEN_RETRY_MAX_LIMIT`].
    pub listen_retry_max: u32,
    /// Reconnect backoff: first delay and cap, ms (doubling).
    pub reconnect_min_ms: u64,
    pub reconnect_max_ms: u64,
    /// How often the oldest pending QueueTag is queried (`TMSTA 01`), ms.
    pub tag_poll_ms: u64,
    /// PTP acceleration time to top speed, ms.
    pub accel_ms: u32,
    /// PTP blending, percent.
    pub blend_pct: u8,
    /// PTP "fine" (precise positioning) flag.
    pub fine: bool,
    /// Bounded motion-command mailbox.
    pub mailbox_capacity: usize,
    /// A joint step above this between two samples (deg) marks the arm as moving.
    pub moving_threshold_deg: f64,
    /// Per-robot DeltaDH calibration.
    pub delta_dh: [DeltaDh; 6],
}

impl Default for Tm5Config {
    fn default() -> Self {
        Tm5Config {
            modbus_addr: "192.168.1.2:502".into(),
            unit_id: 1,
            poll_hz: 50.0,
            listen_node_addr: Some("192.168.1.2:5890".into()),
            connect_timeout_ms: 1000,
            request_timeout_ms: 200,
            script_reply_timeout_ms: 1000,
            listen_retry_max: 2,
            reconnect_min_ms: 100,
            reconnect_max_ms: 5000,
            tag_poll_ms: 50,
            accel_ms: 200,
            blend_pct: 0,
            fine: true,
            mailbox_capacity: 16,
            moving_threshold_deg: 0.01,
            delta_dh: [DeltaDh::default(); 6],
        }
    }
}

/// Largest accepted [`Tm5Config::listen_retry_max`].
pub const LISTEN_RETRY_MAX_LIMIT: u32 = 20;

/// A config value that cannot work.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("tm5 config: {key} = {value}: {rule}")]
pub struct Tm5ConfigError {
    pub key: &'static str,
    pub value: String,
    pub rule: &'static str,
}

/// Validated, parsed form.
#[derive(Clone, Debug)]
pub(crate) struct Tm5Resolved {
    pub modbus: SocketAddr,
    pub listen: Option<SocketAddr>,
    pub poll_period: Duration,
}

impl Tm5Config {
    /// Checks every field (named key, value and rule on failure).
    pub fn validate(&self) -> Result<(), Tm5ConfigError> {
        self.resolve().map(|_| ())
    }

    pub(crate) fn resolve(&self) -> Result<Tm5Resolved, Tm5ConfigError> {
        let err = |key, value: String, rule| Tm5ConfigError { key, value, rule };
        let modbus: SocketAddr = self
            .modbus_addr
            .parse()
            .map_err(|_| err("modbus_addr", self.modbus_addr.clone(), "must be IP:PORT"))?;
        let listen = match &self.listen_node_addr {
            None => None,
            Some(a) => Some(
                a.parse()
                    .map_err(|_| err("listen_node_addr", a.clone(), "must be IP:PORT"))?,
            ),
        };
        if !(self.poll_hz.is_finite() && self.poll_hz >= 0.5 && self.poll_hz <= 1000.0) {
            return Err(err(
                "poll_hz",
                self.poll_hz.to_string(),
                "must be in [0.5, 1000]",
            ));
        }
        for (k, v) in [
            ("connect_timeout_ms", self.connect_timeout_ms),
            ("request_timeout_ms", self.request_timeout_ms),
            ("script_reply_timeout_ms", self.script_reply_timeout_ms),
            ("reconnect_min_ms", self.reconnect_min_ms),
            ("tag_poll_ms", self.tag_poll_ms),
        ] {
            if v == 0 {
                return Err(err(k, "0".into(), "must be > 0"));
            }
        }
        if self.reconnect_max_ms < self.reconnect_min_ms {
            return Err(err(
                "reconnect_max_ms",
                self.reconnect_max_ms.to_string(),
                "must be >= reconnect_min_ms",
            ));
        }
        if self.blend_pct > 100 {
            return Err(err(
                "blend_pct",
                self.blend_pct.to_string(),
                "must be <= 100",
            ));
        }
        if self.listen_retry_max > LISTEN_RETRY_MAX_LIMIT {
            return Err(err(
                "listen_retry_max",
                self.listen_retry_max.to_string(),
                "must be in 0..=20",
            ));
        }
        if self.mailbox_capacity == 0 {
            return Err(err("mailbox_capacity", "0".into(), "must be > 0"));
        }
        Ok(Tm5Resolved {
            modbus,
            listen,
            poll_period: Duration::from_secs_f64(1.0 / self.poll_hz),
        })
    }
}
