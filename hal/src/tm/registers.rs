//! TM5-900 Modbus TCP register map (issue 4 "TM5-900 driver"), pure and `no_std`-friendly.
//!
//! Addresses are the Modbus PDU addresses TM documents (used as-is, no 0/1 offset):
//!
//! | address   | table            | content |
//! |-----------|------------------|---------|
//! | 7001-7012 | input registers  | TCP pose without tool: x, y, z mm, rx, ry, rz deg (float32 x 6) |
//! | 7013-7024 | input registers  | joint angles J1..J6 deg (float32 x 6) |
//! | 7025-7036 | input registers  | TCP pose with tool: x, y, z mm, rx, ry, rz deg (float32 x 6) |
//! | 7201      | discrete input   | error |
//! | 7202      | discrete input   | project running |
//! | 7104      | coil             | play / pause |
//! | 7105      | coil             | stop |
//!
//! Each float32 occupies two registers, high word first (big-endian "AB CD").

/// First status input register.
pub const STATUS_BASE: u16 = 7001;
/// Number of input registers in the status block (3 x 6 float32).
pub const STATUS_LEN: u16 = 36;
pub const POSE_FLANGE_BASE: u16 = 7001;
pub const JOINTS_BASE: u16 = 7013;
pub const POSE_TOOL_BASE: u16 = 7025;
pub const DI_ERROR: u16 = 7201;
pub const DI_PROJECT_RUNNING: u16 = 7202;
/// Number of discrete inputs read from `DI_ERROR`.
pub const DI_LEN: u16 = 2;
pub const COIL_PLAY_PAUSE: u16 = 7104;
pub const COIL_STOP: u16 = 7105;

/// Largest |x|, |y|, |z| a TM5-900 pose can report, mm (reach 900 mm plus margin).
pub const MAX_POSE_MM: f32 = 2000.0;

/// float32 -> (high word, low word).
pub fn f32_to_regs(v: f32) -> [u16; 2] {
    let b = v.to_bits();
    [(b >> 16) as u16, (b & 0xFFFF) as u16]
}

/// (high word, low word) -> float32.
pub fn f32_from_regs(hi: u16, lo: u16) -> f32 {
    f32::from_bits((u32::from(hi) << 16) | u32::from(lo))
}

/// Flags for values a sane controller would never report.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RangeFlags {
    /// Bit i set: joint i is NaN/infinite or outside its limits.
    pub joints_bad: u8,
    /// Some pose component (either pose) is NaN/infinite or out of range.
    pub pose_bad: bool,
}

impl RangeFlags {
    pub fn any(&self) -> bool {
        self.joints_bad != 0 || self.pose_bad
    }
}

/// The decoded status block (vendor units).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StatusBlock {
    /// x, y, z mm, rx, ry, rz deg; flange, without tool.
    pub pose_flange: [f32; 6],
    pub joints_deg: [f32; 6],
    /// x, y, z mm, rx, ry, rz deg; with the active tool.
    pub pose_tool: [f32; 6],
}

/// Wrong-length register slice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("status block needs {STATUS_LEN} registers, got {0}")]
pub struct WrongRegisterCount(pub usize);

fn six(regs: &[u16]) -> [f32; 6] {
    core::array::from_fn(|i| f32_from_regs(regs[2 * i], regs[2 * i + 1]))
}

impl StatusBlock {
    /// Decodes registers 7001..=7036.
    pub fn from_registers(regs: &[u16]) -> Result<Self, WrongRegisterCount> {
        if regs.len() != usize::from(STATUS_LEN) {
            return Err(WrongRegisterCount(regs.len()));
        }
        Ok(StatusBlock {
            pose_flange: six(&regs[0..12]),
            joints_deg: six(&regs[12..24]),
            pose_tool: six(&regs[24..36]),
        })
    }

    /// Encodes into registers 7001..=7036 (peer side).
    pub fn to_registers(&self) -> [u16; STATUS_LEN as usize] {
        let mut r = [0u16; STATUS_LEN as usize];
        for (k, v) in self
            .pose_flange
            .iter()
            .chain(&self.joints_deg)
            .chain(&self.pose_tool)
            .enumerate()
        {
            r[2 * k..2 * k + 2].copy_from_slice(&f32_to_regs(*v));
        }
        r
    }

    /// Flags NaN/infinite values, joints outside `limits_deg` (lower, upper) and poses
    /// beyond [`MAX_POSE_MM`] or with angles beyond +-360 deg.
    pub fn check(&self, limits_deg: &[(f64, f64); 6]) -> RangeFlags {
        let mut f = RangeFlags::default();
        for (i, (q, (lo, hi))) in self.joints_deg.iter().zip(limits_deg).enumerate() {
            let q = f64::from(*q);
            if !q.is_finite() || q < *lo || q > *hi {
                f.joints_bad |= 1 << i;
            }
        }
        for p in [&self.pose_flange, &self.pose_tool] {
            let bad_xyz = p[..3]
                .iter()
                .any(|v| !v.is_finite() || v.abs() > MAX_POSE_MM);
            let bad_rpy = p[3..].iter().any(|v| !v.is_finite() || v.abs() > 360.0);
            f.pose_bad |= bad_xyz || bad_rpy;
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const LIM: [(f64, f64); 6] = [
        (-270.0, 270.0),
        (-180.0, 180.0),
        (-155.0, 155.0),
        (-180.0, 180.0),
        (-180.0, 180.0),
        (-270.0, 270.0),
    ];

    #[test]
    fn golden_word_order() {
        // 1.0f32 = 0x3F80_0000: high word first.
        assert_eq!(f32_to_regs(1.0), [0x3F80, 0x0000]);
        assert_eq!(f32_from_regs(0x42B4, 0x0000), 90.0);
        assert_eq!(f32_from_regs(0xC2B4, 0x0000), -90.0);
    }

    #[test]
    fn block_layout_and_flags() {
        let mut regs = [0u16; 36];
        // joint 3 (index 2) at register 7017 = offset 16
        regs[16..18].copy_from_slice(&f32_to_regs(90.0));
        // tool pose z at 7029 = offset 28
        regs[28..30].copy_from_slice(&f32_to_regs(-5.5));
        let b = StatusBlock::from_registers(&regs).unwrap();
        assert_eq!(b.joints_deg, [0.0, 0.0, 90.0, 0.0, 0.0, 0.0]);
        assert_eq!(b.pose_tool[2], -5.5);
        assert_eq!(b.to_registers(), regs);
        assert!(!b.check(&LIM).any());

        let mut bad = b;
        bad.joints_deg[2] = 170.0; // beyond 155
        bad.joints_deg[5] = f32::NAN;
        let f = bad.check(&LIM);
        assert_eq!(f.joints_bad, 0b100100);
        assert!(!f.pose_bad);
        bad.pose_flange[0] = f32::INFINITY;
        assert!(bad.check(&LIM).pose_bad);
        assert_eq!(
            StatusBlock::from_registers(&regs[..35]),
            Err(WrongRegisterCount(35))
        );
    }

    proptest! {
        #[test]
        fn f32_roundtrip(bits in any::<u32>()) {
            let v = f32::from_bits(bits);
            let [h, l] = f32_to_regs(v);
            prop_assert_eq!(f32_from_regs(h, l).to_bits(), bits);
        }

        #[test]
        fn arbitrary_registers_never_panic(regs in proptest::collection::vec(any::<u16>(), 0..40)) {
            if let Ok(b) = StatusBlock::from_registers(&regs) {
                let _ = b.check(&LIM);
            }
        }
    }
}
