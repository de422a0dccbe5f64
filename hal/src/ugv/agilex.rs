//! AgileX CAN protocol V2 (Bunker / Tracer / Scout family), both directions, `no_std`-friendly
//! (only `core`, fixed-size frames, no allocation). Issue 4 "UGV over CAN"; ARCHITECTURE.md
//! "Hardware abstraction".
//!
//! CAN 2.0B at 500 kbit/s, standard 11-bit ids, multi-byte fields big-endian and signed:
//!
//! | id    | dir     | DLC | layout |
//! |-------|---------|-----|--------|
//! | 0x111 | cmd     | 8   | i16 linear mm/s, i16 angular 0.001 rad/s, i16 lateral mm/s, i16 steering 0.001 rad |
//! | 0x421 | cmd     | 1   | u8 control mode (0x00 standby, 0x01 CAN) |
//! | 0x441 | cmd     | 1   | u8 error-clear code (0x00 all) |
//! | 0x211 | fb      | 8   | u8 vehicle state (0 normal, 1 e-stop, 2 exception), u8 control mode, u16 battery 0.1 V, u16 error bits, u8 reserved, u8 rolling count |
//! | 0x221 | fb      | 8   | layout of 0x111 |
//! | 0x311 | fb      | 8   | i32 left odometry mm, i32 right odometry mm |
//!
//! Decoding accepts 1..=8 bytes for the one-byte commands (senders commonly pad to 8) and
//! exactly 8 for the others; anything else is a typed [`DecodeError`].

use super::frame::CanFrame;

pub const ID_MOTION_CMD: u16 = 0x111;
pub const ID_MODE_CMD: u16 = 0x421;
pub const ID_CLEAR_ERRORS: u16 = 0x441;
pub const ID_SYSTEM_STATE: u16 = 0x211;
pub const ID_MOTION_STATE: u16 = 0x221;
pub const ID_ODOMETRY: u16 = 0x311;

/// Control mode byte of 0x421 / 0x211 byte 1.
pub const MODE_STANDBY: u8 = 0x00;
pub const MODE_CAN: u8 = 0x01;
/// 0x441 code: clear all errors.
pub const CLEAR_ALL_ERRORS: u8 = 0x00;

/// 0x111 command and 0x221 feedback share this layout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Motion {
    pub linear_mm_s: i16,
    pub angular_mrad_s: i16,
    pub lateral_mm_s: i16,
    pub steering_mrad: i16,
}

impl Motion {
    /// Converts SI values, saturating at the i16 range (a NaN becomes 0).
    pub fn from_si(linear_mps: f64, angular_radps: f64) -> Self {
        Motion {
            linear_mm_s: sat_i16(linear_mps * 1000.0),
            angular_mrad_s: sat_i16(angular_radps * 1000.0),
            lateral_mm_s: 0,
            steering_mrad: 0,
        }
    }
    pub fn linear_mps(&self) -> f64 {
        f64::from(self.linear_mm_s) * 1e-3
    }
    pub fn angular_radps(&self) -> f64 {
        f64::from(self.angular_mrad_s) * 1e-3
    }
    pub fn is_zero(&self) -> bool {
        *self == Motion::default()
    }
}

fn sat_i16(v: f64) -> i16 {
    if v.is_nan() {
        0
    } else {
        // `as` saturates for floats.
        v.round() as i16
    }
}

/// Vehicle state byte of 0x211.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum VehicleStateCode {
    Normal = 0,
    EStop = 1,
    Exception = 2,
}

/// 0x211 system state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SystemState {
    pub vehicle_state: VehicleStateCode,
    pub control_mode: u8,
    /// Battery voltage in 0.1 V.
    pub battery_dv: u16,
    pub error_bits: u16,
    pub rolling_count: u8,
}

impl SystemState {
    pub fn battery_v(&self) -> f64 {
        f64::from(self.battery_dv) * 0.1
    }
}

/// 0x311 odometry, mm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Odometry {
    pub left_mm: i32,
    pub right_mm: i32,
}

/// Every V2 message this crate speaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AgxMessage {
    /// 0x111
    MotionCommand(Motion),
    /// 0x421, raw mode byte
    ModeCommand(u8),
    /// 0x441, raw code byte
    ClearErrors(u8),
    /// 0x211
    SystemState(SystemState),
    /// 0x221
    MotionState(Motion),
    /// 0x311
    Odometry(Odometry),
}

/// Why a CAN frame is not a valid V2 message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("unknown CAN id {0:#x}")]
    UnknownId(u32),
    #[error("extended id {0:#x} (protocol V2 uses standard ids)")]
    ExtendedId(u32),
    #[error("remote/error/FD frame with id {0:#x}")]
    NotClassicDataFrame(u32),
    #[error("id {id:#x}: DLC {dlc}, expected {expected}")]
    WrongDlc { id: u16, dlc: u8, expected: u8 },
    #[error("id {id:#x}: byte {byte} has invalid value {value:#x}")]
    BadValue { id: u16, byte: u8, value: u8 },
}

fn be_i16(d: &[u8], i: usize) -> i16 {
    i16::from_be_bytes([d[i], d[i + 1]])
}
fn be_u16(d: &[u8], i: usize) -> u16 {
    u16::from_be_bytes([d[i], d[i + 1]])
}
fn be_i32(d: &[u8], i: usize) -> i32 {
    i32::from_be_bytes([d[i], d[i + 1], d[i + 2], d[i + 3]])
}

fn motion_bytes(m: &Motion) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[0..2].copy_from_slice(&m.linear_mm_s.to_be_bytes());
    b[2..4].copy_from_slice(&m.angular_mrad_s.to_be_bytes());
    b[4..6].copy_from_slice(&m.lateral_mm_s.to_be_bytes());
    b[6..8].copy_from_slice(&m.steering_mrad.to_be_bytes());
    b
}

fn classic(id: u16, payload: &[u8]) -> CanFrame {
    // Ids are the constants above and payloads are <= 8 bytes: construction cannot fail.
    let mut data = [0u8; super::frame::CANFD_MAX_DLEN];
    data[..payload.len()].copy_from_slice(payload);
    CanFrame {
        id: u32::from(id),
        extended: false,
        rtr: false,
        err: false,
        fd_flags: None,
        len: payload.len() as u8,
        data,
    }
}

impl AgxMessage {
    /// The CAN id of this message.
    pub fn id(&self) -> u16 {
        match self {
            AgxMessage::MotionCommand(_) => ID_MOTION_CMD,
            AgxMessage::ModeCommand(_) => ID_MODE_CMD,
            AgxMessage::ClearErrors(_) => ID_CLEAR_ERRORS,
            AgxMessage::SystemState(_) => ID_SYSTEM_STATE,
            AgxMessage::MotionState(_) => ID_MOTION_STATE,
            AgxMessage::Odometry(_) => ID_ODOMETRY,
        }
    }

    /// Encodes into a classic CAN frame.
    pub fn encode(&self) -> CanFrame {
        match self {
            AgxMessage::MotionCommand(m) => classic(ID_MOTION_CMD, &motion_bytes(m)),
            AgxMessage::MotionState(m) => classic(ID_MOTION_STATE, &motion_bytes(m)),
            AgxMessage::ModeCommand(b) => classic(ID_MODE_CMD, &[*b]),
            AgxMessage::ClearErrors(b) => classic(ID_CLEAR_ERRORS, &[*b]),
            AgxMessage::SystemState(s) => {
                let mut b = [0u8; 8];
                b[0] = s.vehicle_state as u8;
                b[1] = s.control_mode;
                b[2..4].copy_from_slice(&s.battery_dv.to_be_bytes());
                b[4..6].copy_from_slice(&s.error_bits.to_be_bytes());
                b[7] = s.rolling_count;
                classic(ID_SYSTEM_STATE, &b)
            }
            AgxMessage::Odometry(o) => {
                let mut b = [0u8; 8];
                b[0..4].copy_from_slice(&o.left_mm.to_be_bytes());
                b[4..8].copy_from_slice(&o.right_mm.to_be_bytes());
                classic(ID_ODOMETRY, &b)
            }
        }
    }

    /// Decodes a received frame. Never panics (property-tested).
    pub fn decode(f: &CanFrame) -> Result<AgxMessage, DecodeError> {
        if f.extended {
            return Err(DecodeError::ExtendedId(f.id));
        }
        if f.rtr || f.err || f.fd_flags.is_some() || usize::from(f.len) > 8 {
            return Err(DecodeError::NotClassicDataFrame(f.id));
        }
        let id = match u16::try_from(f.id) {
            Ok(id) => id,
            Err(_) => return Err(DecodeError::UnknownId(f.id)),
        };
        let d = f.payload();
        let dlc = f.len;
        let need8 = |id: u16| {
            if dlc == 8 {
                Ok(())
            } else {
                Err(DecodeError::WrongDlc {
                    id,
                    dlc,
                    expected: 8,
                })
            }
        };
        let need1 = |id: u16| {
            if (1..=8).contains(&dlc) {
                Ok(())
            } else {
                Err(DecodeError::WrongDlc {
                    id,
                    dlc,
                    expected: 1,
                })
            }
        };
        let motion = |d: &[u8]| Motion {
            linear_mm_s: be_i16(d, 0),
            angular_mrad_s: be_i16(d, 2),
            lateral_mm_s: be_i16(d, 4),
            steering_mrad: be_i16(d, 6),
        };
        match id {
            ID_MOTION_CMD => {
                need8(id)?;
                Ok(AgxMessage::MotionCommand(motion(d)))
            }
            ID_MOTION_STATE => {
                need8(id)?;
                Ok(AgxMessage::MotionState(motion(d)))
            }
            ID_MODE_CMD => {
                need1(id)?;
                Ok(AgxMessage::ModeCommand(d[0]))
            }
            ID_CLEAR_ERRORS => {
                need1(id)?;
                Ok(AgxMessage::ClearErrors(d[0]))
            }
            ID_SYSTEM_STATE => {
                need8(id)?;
                let vehicle_state = match d[0] {
                    0 => VehicleStateCode::Normal,
                    1 => VehicleStateCode::EStop,
                    2 => VehicleStateCode::Exception,
                    v => {
                        return Err(DecodeError::BadValue {
                            id,
                            byte: 0,
                            value: v,
                        })
                    }
                };
                Ok(AgxMessage::SystemState(SystemState {
                    vehicle_state,
                    control_mode: d[1],
                    battery_dv: be_u16(d, 2),
                    error_bits: be_u16(d, 4),
                    rolling_count: d[7],
                }))
            }
            ID_ODOMETRY => {
                need8(id)?;
                Ok(AgxMessage::Odometry(Odometry {
                    left_mm: be_i32(d, 0),
                    right_mm: be_i32(d, 4),
                }))
            }
            _ => Err(DecodeError::UnknownId(f.id)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn bytes(f: &CanFrame) -> &[u8] {
        f.payload()
    }

    #[test]
    fn golden_motion_command() {
        // 0.5 m/s forward, -0.1 rad/s: 500 = 0x01F4, -100 = 0xFF9C.
        let f = AgxMessage::MotionCommand(Motion::from_si(0.5, -0.1)).encode();
        assert_eq!(f.id, 0x111);
        assert!(!f.extended);
        assert_eq!(bytes(&f), &[0x01, 0xF4, 0xFF, 0x9C, 0, 0, 0, 0]);
        assert_eq!(
            AgxMessage::decode(&f).unwrap(),
            AgxMessage::MotionCommand(Motion {
                linear_mm_s: 500,
                angular_mrad_s: -100,
                lateral_mm_s: 0,
                steering_mrad: 0
            })
        );
    }

    #[test]
    fn golden_mode_and_clear() {
        let f = AgxMessage::ModeCommand(MODE_CAN).encode();
        assert_eq!((f.id, bytes(&f)), (0x421, &[0x01][..]));
        let f = AgxMessage::ClearErrors(CLEAR_ALL_ERRORS).encode();
        assert_eq!((f.id, bytes(&f)), (0x441, &[0x00][..]));
        // Padded to 8 bytes still decodes.
        let f = CanFrame::new_standard(0x421, &[1, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(AgxMessage::decode(&f), Ok(AgxMessage::ModeCommand(1)));
    }

    #[test]
    fn golden_system_state() {
        // e-stop, CAN mode, 25.6 V (256 = 0x0100), error bits 0x0102, rolling count 7.
        let f = CanFrame::new_standard(0x211, &[0x01, 0x01, 0x01, 0x00, 0x01, 0x02, 0x00, 0x07])
            .unwrap();
        let m = AgxMessage::decode(&f).unwrap();
        let AgxMessage::SystemState(s) = m else {
            panic!("{m:?}")
        };
        assert_eq!(s.vehicle_state, VehicleStateCode::EStop);
        assert_eq!(s.control_mode, 1);
        assert!((s.battery_v() - 25.6).abs() < 1e-9);
        assert_eq!(s.error_bits, 0x0102);
        assert_eq!(s.rolling_count, 7);
        assert_eq!(m.encode(), f);
    }

    #[test]
    fn golden_odometry_negative() {
        let f = CanFrame::new_standard(0x311, &[0xFF, 0xFF, 0xFF, 0xFE, 0x00, 0x00, 0x03, 0xE8])
            .unwrap();
        assert_eq!(
            AgxMessage::decode(&f).unwrap(),
            AgxMessage::Odometry(Odometry {
                left_mm: -2,
                right_mm: 1000
            })
        );
    }

    #[test]
    fn typed_errors() {
        let f = CanFrame::new_standard(0x123, &[0; 8]).unwrap();
        assert_eq!(AgxMessage::decode(&f), Err(DecodeError::UnknownId(0x123)));
        let f = CanFrame::new_standard(0x221, &[0; 7]).unwrap();
        assert_eq!(
            AgxMessage::decode(&f),
            Err(DecodeError::WrongDlc {
                id: 0x221,
                dlc: 7,
                expected: 8
            })
        );
        let f = CanFrame::new_standard(0x421, &[]).unwrap();
        assert!(matches!(
            AgxMessage::decode(&f),
            Err(DecodeError::WrongDlc { id: 0x421, .. })
        ));
        let f = CanFrame::new_classic(0x211, true, &[0; 8]).unwrap();
        assert_eq!(AgxMessage::decode(&f), Err(DecodeError::ExtendedId(0x211)));
        let f = CanFrame::new_standard(0x211, &[9, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        assert!(matches!(
            AgxMessage::decode(&f),
            Err(DecodeError::BadValue {
                byte: 0,
                value: 9,
                ..
            })
        ));
    }

    #[test]
    fn si_conversion_saturates() {
        let m = Motion::from_si(100.0, f64::NAN);
        assert_eq!(m.linear_mm_s, i16::MAX);
        assert_eq!(m.angular_mrad_s, 0);
    }

    fn arb_msg() -> impl Strategy<Value = AgxMessage> {
        let motion =
            (any::<i16>(), any::<i16>(), any::<i16>(), any::<i16>()).prop_map(|(a, b, c, d)| {
                Motion {
                    linear_mm_s: a,
                    angular_mrad_s: b,
                    lateral_mm_s: c,
                    steering_mrad: d,
                }
            });
        prop_oneof![
            motion.clone().prop_map(AgxMessage::MotionCommand),
            motion.prop_map(AgxMessage::MotionState),
            any::<u8>().prop_map(AgxMessage::ModeCommand),
            any::<u8>().prop_map(AgxMessage::ClearErrors),
            (0u8..3, any::<u8>(), any::<u16>(), any::<u16>(), any::<u8>()).prop_map(
                |(v, m, b, e, r)| AgxMessage::SystemState(SystemState {
                    vehicle_state: [
                        VehicleStateCode::Normal,
                        VehicleStateCode::EStop,
                        VehicleStateCode::Exception
                    ][v as usize],
                    control_mode: m,
                    battery_dv: b,
                    error_bits: e,
                    rolling_count: r
                })
            ),
            (any::<i32>(), any::<i32>()).prop_map(|(l, r)| AgxMessage::Odometry(Odometry {
                left_mm: l,
                right_mm: r
            })),
        ]
    }

    proptest! {
        #[test]
        fn roundtrip(m in arb_msg()) {
            prop_assert_eq!(AgxMessage::decode(&m.encode()), Ok(m));
        }

        #[test]
        fn decode_arbitrary_never_panics(
            id in any::<u32>(), ext in any::<bool>(), rtr in any::<bool>(), err in any::<bool>(),
            fd in proptest::option::of(any::<u8>()), len in any::<u8>(),
            data in proptest::collection::vec(any::<u8>(), 64)
        ) {
            let mut d = [0u8; 64];
            d.copy_from_slice(&data);
            let f = CanFrame { id, extended: ext, rtr, err, fd_flags: fd, len, data: d };
            let _ = AgxMessage::decode(&f);
            let _ = f.payload();
            let _ = f.linux_can_id();
        }
    }
}
