//! Scripted fault plans for the mock peers (issue 7 "Mock peers": drop, delay, stall, corrupt,
//! disconnect, e-stop at time t; plus error bits, Modbus exceptions and Listen Node
//! ERROR / CPERR replies).
//!
//! A [`FaultPlan`] is plain data (serde, TOML-able); a mock turns it into a [`FaultSchedule`]
//! anchored at its start instant. Every event becomes active at `at_ms` after the start and stays
//! active until `duration_ms` has passed and/or it has affected `count` messages. When neither is
//! given, message faults (drop, corrupt, exception, error/CPERR reply, disconnect) act once and
//! window faults (stall, delay, e-stop, error bits, arm error) last until the mock stops.
//!
//! ```toml
//! [[event]]
//! at_ms = 1000
//! duration_ms = 2000
//! kind = "stall"
//! channel = "modbus"
//!
//! [[event]]
//! at_ms = 3000
//! count = 3
//! kind = "corrupt"
//! channel = "can"
//! corruption = "wrong_dlc"
//! ```

use serde::{Deserialize, Serialize};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The link of a mock a fault acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// mock-tm: the Modbus TCP status server.
    Modbus,
    /// mock-tm: the Listen Node TCP server.
    ListenNode,
    /// mock-ugv: the CAN link (cannelloni UDP or SocketCAN).
    Can,
}

/// How a reply / frame is damaged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Corruption {
    /// Listen Node: wrong `*CS` checksum.
    BadChecksum,
    /// Listen Node: LEN field not matching DATA.
    BadLength,
    /// Listen Node: unknown header (`$TMXXX`).
    BadHeader,
    /// CAN: a feedback frame with the wrong data length code.
    WrongDlc,
    /// CAN: a frame with an id the protocol does not define.
    UnknownId,
    /// cannelloni: header version byte != 2.
    BadVersion,
    /// Any channel: the datagram / reply is cut short.
    Truncated,
    /// Modbus: MBAP transaction id does not match the request.
    BadTransactionId,
    /// Modbus: MBAP protocol id != 0.
    BadProtocolId,
    /// Modbus: fewer registers / bits than requested.
    ShortReply,
    /// Any channel: random-looking bytes instead of a reply.
    Garbage,
    /// Modbus: while active (a window, `duration_ms`), the status block reports J2 at 200 deg,
    /// beyond its +-180 deg limit (issue 4 "out-of-range values are flagged").
    JointBeyondLimit,
}

/// One fault kind. Message faults act on individual replies / frames of `channel`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Fault {
    /// Swallow replies / frames silently (the request is still executed).
    Drop { channel: Channel },
    /// Hold every reply / frame back by `delay_ms`.
    Delay { channel: Channel, delay_ms: u64 },
    /// Stop answering: requests are not processed, no feedback is sent, for the window.
    Stall { channel: Channel },
    /// Damage replies / frames.
    Corrupt {
        channel: Channel,
        corruption: Corruption,
    },
    /// Close the TCP connection(s) (UGV: the peer dies and forgets CAN mode); with a
    /// `duration_ms`, new connections are refused / the UGV stays silent for the window.
    Disconnect { channel: Channel },
    /// UGV: vehicle state e-stop (0x211 byte 0 = 1) for the window.
    #[serde(rename = "estop")]
    EStop,
    /// UGV: error bits (0x211 bytes 4-5) for the window.
    ErrorBits { bits: u16 },
    /// TM: the error discrete input 7201 is set for the window.
    ArmError,
    /// TM: Modbus exception reply with this code instead of data.
    ModbusException { code: u8 },
    /// TM: Listen Node answers a `$TMSCT` with `ID,ERROR;1;2` (script not executed).
    ListenNodeError,
    /// TM: Listen Node answers with `$CPERR,2,<code>` (packet not executed).
    ListenNodeCperr { code: u8 },
}

impl Fault {
    /// The channel whose messages this fault acts on; `None` for state faults.
    pub fn channel(&self) -> Option<Channel> {
        match *self {
            Fault::Drop { channel }
            | Fault::Delay { channel, .. }
            | Fault::Stall { channel }
            | Fault::Corrupt { channel, .. }
            | Fault::Disconnect { channel } => Some(channel),
            Fault::ModbusException { .. } => Some(Channel::Modbus),
            Fault::ListenNodeError | Fault::ListenNodeCperr { .. } => Some(Channel::ListenNode),
            Fault::EStop | Fault::ErrorBits { .. } | Fault::ArmError => None,
        }
    }

    /// True for faults that act once per message by default (count = 1 when unbounded).
    fn is_one_shot_by_default(&self) -> bool {
        matches!(
            self,
            Fault::Drop { .. }
                | Fault::Corrupt { .. }
                | Fault::Disconnect { .. }
                | Fault::ModbusException { .. }
                | Fault::ListenNodeError
                | Fault::ListenNodeCperr { .. }
        )
    }
}

/// One scripted fault.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaultEvent {
    /// Activation time after the mock's start, ms.
    pub at_ms: u64,
    /// Active window length, ms (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_ms: Option<u64>,
    /// Number of messages affected (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count: Option<u32>,
    #[serde(flatten)]
    pub fault: Fault,
}

impl FaultEvent {
    pub fn at(at_ms: u64, fault: Fault) -> Self {
        FaultEvent {
            at_ms,
            duration_ms: None,
            count: None,
            fault,
        }
    }
    pub fn for_ms(mut self, duration_ms: u64) -> Self {
        self.duration_ms = Some(duration_ms);
        self
    }
    pub fn times(mut self, count: u32) -> Self {
        self.count = Some(count);
        self
    }
}

/// A scripted list of faults.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FaultPlan {
    #[serde(default, rename = "event")]
    pub events: Vec<FaultEvent>,
}

/// Errors loading a fault plan.
#[derive(Debug, thiserror::Error)]
pub enum FaultPlanError {
    #[error("fault plan: cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("fault plan: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("fault plan event {index}: {rule}")]
    Invalid { index: usize, rule: &'static str },
}

impl FaultPlan {
    pub fn none() -> Self {
        Self::default()
    }
    pub fn with(mut self, ev: FaultEvent) -> Self {
        self.events.push(ev);
        self
    }

    /// Parses and validates a TOML plan (`[[event]]` tables).
    pub fn from_toml(text: &str) -> Result<Self, FaultPlanError> {
        let plan: FaultPlan = toml::from_str(text)?;
        plan.validate()?;
        Ok(plan)
    }

    pub fn load(path: &std::path::Path) -> Result<Self, FaultPlanError> {
        let text = std::fs::read_to_string(path).map_err(|source| FaultPlanError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    pub fn validate(&self) -> Result<(), FaultPlanError> {
        for (index, ev) in self.events.iter().enumerate() {
            if ev.count == Some(0) {
                return Err(FaultPlanError::Invalid {
                    index,
                    rule: "count must be >= 1",
                });
            }
            if ev.duration_ms == Some(0) {
                return Err(FaultPlanError::Invalid {
                    index,
                    rule: "duration_ms must be >= 1",
                });
            }
            if let Fault::ListenNodeCperr { code } = ev.fault {
                if !matches!(code, 0x01..=0x04 | 0xF1) {
                    return Err(FaultPlanError::Invalid {
                        index,
                        rule: "CPERR code must be 01, 02, 03, 04 or F1",
                    });
                }
            }
        }
        Ok(())
    }
}

#[derive(Clone, Debug)]
struct Slot {
    ev: FaultEvent,
    at: Instant,
    remaining: Option<u32>,
    first_applied: Option<Instant>,
    applied: u64,
}

impl Slot {
    fn active(&self, now: Instant) -> bool {
        if now < self.at {
            return false;
        }
        if let Some(d) = self.ev.duration_ms {
            if now >= self.at + Duration::from_millis(d) {
                return false;
            }
        }
        self.remaining != Some(0)
    }
}

/// When and how often one event acted (for detection-latency measurements).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AppliedFault {
    pub index: usize,
    pub fault: Fault,
    /// Scheduled activation.
    pub at: Instant,
    /// First message / tick it affected.
    pub first_applied: Option<Instant>,
    /// Messages / ticks affected so far.
    pub applied: u64,
}

/// A plan anchored at a start instant; shared by a mock's tasks. Events can be added at run time.
#[derive(Debug)]
pub struct FaultSchedule {
    start: Instant,
    slots: Mutex<Vec<Slot>>,
}

impl FaultSchedule {
    pub fn new(plan: &FaultPlan, start: Instant) -> Self {
        let s = FaultSchedule {
            start,
            slots: Mutex::new(Vec::new()),
        };
        for ev in &plan.events {
            s.push(*ev, start + Duration::from_millis(ev.at_ms));
        }
        s
    }

    pub fn start(&self) -> Instant {
        self.start
    }

    fn push(&self, ev: FaultEvent, at: Instant) -> usize {
        let remaining = match (ev.count, ev.duration_ms) {
            (Some(c), _) => Some(c),
            (None, None) if ev.fault.is_one_shot_by_default() => Some(1),
            _ => None,
        };
        let mut slots = self.lock();
        slots.push(Slot {
            ev,
            at,
            remaining,
            first_applied: None,
            applied: 0,
        });
        slots.len() - 1
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Slot>> {
        // A panicking holder cannot leave the slots inconsistent (plain data): recover.
        self.slots.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Adds a fault active from now (`ev.at_ms` is ignored); returns its index and activation instant.
    pub fn inject_now(&self, ev: FaultEvent) -> (usize, Instant) {
        let now = Instant::now();
        (self.push(ev, now), now)
    }

    /// Consumes one occurrence of the first active message fault on `channel` accepted by
    /// `accept` (each mock accepts the kinds it implements at that point of its protocol).
    pub fn take(
        &self,
        channel: Channel,
        now: Instant,
        accept: impl Fn(&Fault) -> bool,
    ) -> Option<Fault> {
        let mut slots = self.lock();
        for s in slots.iter_mut() {
            if s.ev.fault.channel() == Some(channel) && s.active(now) && accept(&s.ev.fault) {
                if let Some(r) = s.remaining.as_mut() {
                    *r -= 1;
                }
                s.first_applied.get_or_insert(now);
                s.applied += 1;
                return Some(s.ev.fault);
            }
        }
        None
    }

    /// The first active fault accepted by `accept`, without consuming a count (window faults:
    /// stall, delay, e-stop, error bits, arm error). Marks it applied.
    pub fn active(&self, now: Instant, accept: impl Fn(&Fault) -> bool) -> Option<Fault> {
        let mut slots = self.lock();
        for s in slots.iter_mut() {
            if s.active(now) && accept(&s.ev.fault) {
                s.first_applied.get_or_insert(now);
                s.applied += 1;
                return Some(s.ev.fault);
            }
        }
        None
    }

    /// Like [`FaultSchedule::active`], also returning when the window ends (`None` = open-ended
    /// or count-bounded).
    pub fn active_until(
        &self,
        now: Instant,
        accept: impl Fn(&Fault) -> bool,
    ) -> Option<(Fault, Option<Instant>)> {
        let mut slots = self.lock();
        for s in slots.iter_mut() {
            if s.active(now) && accept(&s.ev.fault) {
                s.first_applied.get_or_insert(now);
                s.applied += 1;
                let end = s.ev.duration_ms.map(|d| s.at + Duration::from_millis(d));
                return Some((s.ev.fault, end));
            }
        }
        None
    }

    /// Snapshot of every event and how it acted.
    pub fn applied(&self) -> Vec<AppliedFault> {
        self.lock()
            .iter()
            .enumerate()
            .map(|(index, s)| AppliedFault {
                index,
                fault: s.ev.fault,
                at: s.at,
                first_applied: s.first_applied,
                applied: s.applied,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_defaults() {
        let text = r#"
            [[event]]
            at_ms = 1000
            duration_ms = 2000
            kind = "stall"
            channel = "modbus"

            [[event]]
            at_ms = 3000
            count = 3
            kind = "corrupt"
            channel = "can"
            corruption = "wrong_dlc"

            [[event]]
            at_ms = 10
            kind = "listen_node_cperr"
            code = 2
        "#;
        let plan = FaultPlan::from_toml(text).expect("parses");
        assert_eq!(plan.events.len(), 3);
        assert_eq!(
            plan.events[1].fault,
            Fault::Corrupt {
                channel: Channel::Can,
                corruption: Corruption::WrongDlc
            }
        );
        let again = FaultPlan::from_toml(&plan.to_toml()).expect("round trip");
        assert_eq!(again, plan);
    }

    #[test]
    fn invalid_plans_name_the_rule() {
        let bad = "[[event]]\nat_ms = 1\ncount = 0\nkind = \"estop\"\n";
        let e = FaultPlan::from_toml(bad).unwrap_err();
        assert!(e.to_string().contains("count"), "{e}");
        let bad = "[[event]]\nat_ms = 1\nkind = \"listen_node_cperr\"\ncode = 7\n";
        assert!(FaultPlan::from_toml(bad).is_err());
        let bad = "[[event]]\nat_ms = 1\nkind = \"warp_drive\"\n";
        assert!(FaultPlan::from_toml(bad).is_err());
    }

    #[test]
    fn windows_and_counts() {
        let t0 = Instant::now();
        let plan = FaultPlan::none()
            .with(
                FaultEvent::at(
                    100,
                    Fault::Stall {
                        channel: Channel::Modbus,
                    },
                )
                .for_ms(50),
            )
            .with(FaultEvent::at(
                0,
                Fault::Drop {
                    channel: Channel::Can,
                },
            ));
        let s = FaultSchedule::new(&plan, t0);
        let ms = |m| t0 + Duration::from_millis(m);
        let stall = |f: &Fault| matches!(f, Fault::Stall { .. });
        assert!(s.active(ms(99), stall).is_none());
        assert!(s.active(ms(100), stall).is_some());
        assert!(s.active(ms(149), stall).is_some());
        assert!(s.active(ms(150), stall).is_none());
        // The drop acts exactly once by default.
        assert!(s.take(Channel::Can, ms(1), |_| true).is_some());
        assert!(s.take(Channel::Can, ms(2), |_| true).is_none());
        // ...and not on another channel.
        assert!(s.take(Channel::ListenNode, ms(1), |_| true).is_none());
        let applied = s.applied();
        assert_eq!(applied[1].applied, 1);
        assert_eq!(applied[1].first_applied, Some(ms(1)));
        // Run-time injection.
        let (i, _) = s.inject_now(FaultEvent::at(0, Fault::EStop).for_ms(10_000));
        assert_eq!(i, 2);
        assert!(s
            .active(Instant::now(), |f| matches!(f, Fault::EStop))
            .is_some());
    }
}
