//! The mock TM5-900's motion model: a FIFO motion queue (`PTP("JPP",...)` and `QueueTag`
//! markers) executed with synchronised trapezoidal joint profiles at the vendor speed limits
//! (issue 4: 180 deg/s J1-J3, 225 deg/s J4-J6, scaled by the script's vel%; the ramp time is
//! the script's acc_ms). The model is stepped by wall-clock deltas; `Pause()` freezes it,
//! `StopAndClearBuffer()` stops at the current joints and drops the queue.

use hal::kinematics::dh::TM5_900_MAX_SPEED_DEG_S;
use hal::Joints;
use std::collections::VecDeque;
use std::time::Duration;

/// One queued item.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum QueueItem {
    /// Joint-space point-to-point move.
    Ptp {
        target_rad: Joints,
        /// Fraction (0, 1] of the vendor joint speed limits.
        speed_frac: f64,
        /// Time to ramp to full speed (trapezoid), seconds.
        ramp_s: f64,
        /// The Listen Node script id that queued it (for duplicate detection).
        script_id: u32,
    },
    /// `QueueTag(n)`: completes when every motion queued before it has finished.
    Tag(u32),
}

#[derive(Clone, Copy, Debug)]
struct Segment {
    from: Joints,
    to: Joints,
    duration_s: f64,
    ramp_s: f64,
    elapsed_s: f64,
}

impl Segment {
    fn plan(from: Joints, to: Joints, speed_frac: f64, ramp_s: f64) -> Self {
        let frac = speed_frac.clamp(1e-3, 1.0);
        // Slowest joint at constant top speed decides the duration; the trapezoid adds one ramp.
        let mut cruise_s: f64 = 0.0;
        for i in 0..6 {
            let vmax = TM5_900_MAX_SPEED_DEG_S[i].to_radians() * frac;
            cruise_s = cruise_s.max((to[i] - from[i]).abs() / vmax);
        }
        let ramp_s = ramp_s.clamp(0.0, 2.0);
        let (duration_s, ramp_s) = if cruise_s <= 0.0 {
            (0.0, 0.0)
        } else if cruise_s >= ramp_s {
            (cruise_s + ramp_s, ramp_s)
        } else {
            // Triangle: never reaches top speed; keep peak speed within the limit.
            let t = 2.0 * (cruise_s * ramp_s).sqrt();
            (t, t / 2.0)
        };
        Segment {
            from,
            to,
            duration_s,
            ramp_s,
            elapsed_s: 0.0,
        }
    }

    /// Normalised progress in [0, 1] of a symmetric trapezoidal velocity profile.
    fn progress(&self) -> f64 {
        let (t, big_t, r) = (self.elapsed_s, self.duration_s, self.ramp_s);
        if big_t <= 0.0 || t >= big_t {
            return 1.0;
        }
        if r <= 0.0 {
            return t / big_t;
        }
        let v = 1.0 / (big_t - r); // peak normalised speed
        if t < r {
            0.5 * v * t * t / r
        } else if t <= big_t - r {
            0.5 * v * r + v * (t - r)
        } else {
            let td = big_t - t;
            1.0 - 0.5 * v * td * td / r
        }
    }

    fn joints(&self) -> Joints {
        let s = self.progress();
        let mut q = self.from;
        for (i, qi) in q.iter_mut().enumerate() {
            *qi = self.from[i] + s * (self.to[i] - self.from[i]);
        }
        q
    }

    fn done(&self) -> bool {
        self.elapsed_s >= self.duration_s
    }
}

/// A finished or started motion (the mock's audit trail).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionRecord {
    pub script_id: u32,
    pub target_rad: Joints,
    /// True once the arm reached the target (false if stopped / cleared first).
    pub completed: bool,
}

/// Joint-space arm with a motion queue.
#[derive(Clone, Debug)]
pub struct ArmModel {
    q: Joints,
    queue: VecDeque<QueueItem>,
    current: Option<(Segment, usize)>,
    paused: bool,
    completed_tag: u32,
    /// Tags that completed since the last [`ArmModel::drain_completed_tags`].
    new_tags: Vec<u32>,
    motions: Vec<MotionRecord>,
}

impl ArmModel {
    pub fn new(q0: Joints) -> Self {
        ArmModel {
            q: q0,
            queue: VecDeque::new(),
            current: None,
            paused: false,
            completed_tag: 0,
            new_tags: Vec::new(),
            motions: Vec::new(),
        }
    }

    pub fn joints(&self) -> Joints {
        self.q
    }
    pub fn moving(&self) -> bool {
        self.current.is_some() && !self.paused
    }
    pub fn paused(&self) -> bool {
        self.paused
    }
    pub fn queue_len(&self) -> usize {
        self.queue.len() + usize::from(self.current.is_some())
    }
    /// Highest completed `QueueTag` so far (0 = none).
    pub fn completed_tag(&self) -> u32 {
        self.completed_tag
    }
    /// Every motion the arm started, in order.
    pub fn motions(&self) -> &[MotionRecord] {
        &self.motions
    }

    pub fn enqueue(&mut self, item: QueueItem) {
        self.queue.push_back(item);
        // A tag at the head of an idle queue completes at once.
        self.advance_queue();
    }

    /// `StopAndClearBuffer()`: stop where we are, drop the queue (pending tags never complete).
    pub fn stop_and_clear(&mut self) {
        self.current = None;
        self.queue.clear();
        self.paused = false;
    }
    pub fn pause(&mut self) {
        self.paused = true;
    }
    pub fn resume(&mut self) {
        self.paused = false;
    }

    /// Tags completed since the last call (for unsolicited `$TMSTA` 01 notifications).
    pub fn drain_completed_tags(&mut self) -> Vec<u32> {
        std::mem::take(&mut self.new_tags)
    }

    /// Tag status: `Some(true)` completed, `Some(false)` queued, `None` unknown.
    pub fn tag_status(&self, tag: u32) -> Option<bool> {
        if self.queue.iter().any(|i| *i == QueueItem::Tag(tag)) {
            Some(false)
        } else if tag != 0 && tag <= self.completed_tag {
            Some(true)
        } else {
            None
        }
    }

    fn advance_queue(&mut self) {
        while self.current.is_none() {
            match self.queue.pop_front() {
                None => break,
                Some(QueueItem::Tag(n)) => {
                    self.completed_tag = self.completed_tag.max(n);
                    self.new_tags.push(n);
                }
                Some(QueueItem::Ptp {
                    target_rad,
                    speed_frac,
                    ramp_s,
                    script_id,
                }) => {
                    let seg = Segment::plan(self.q, target_rad, speed_frac, ramp_s);
                    self.motions.push(MotionRecord {
                        script_id,
                        target_rad,
                        completed: false,
                    });
                    self.current = Some((seg, self.motions.len() - 1));
                }
            }
        }
    }

    /// Advances the motion by `dt` (frozen while paused).
    pub fn step(&mut self, dt: Duration) {
        if self.paused {
            return;
        }
        let mut left_s = dt.as_secs_f64();
        while let Some((seg, idx)) = self.current.as_mut() {
            let room = seg.duration_s - seg.elapsed_s;
            let used = left_s.min(room.max(0.0));
            seg.elapsed_s += used;
            left_s -= used;
            self.q = seg.joints();
            if seg.done() {
                self.q = seg.to;
                self.motions[*idx].completed = true;
                self.current = None;
                self.advance_queue();
                if left_s <= 0.0 {
                    break;
                }
            } else {
                break;
            }
        }
        self.advance_queue();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ptp(target: Joints, frac: f64) -> QueueItem {
        QueueItem::Ptp {
            target_rad: target,
            speed_frac: frac,
            ramp_s: 0.1,
            script_id: 1,
        }
    }

    #[test]
    fn move_respects_speed_limit_and_completes_tag() {
        let mut arm = ArmModel::new([0.0; 6]);
        let target = [90f64.to_radians(), 0.0, 0.0, 0.0, 0.0, 0.0];
        arm.enqueue(ptp(target, 1.0));
        arm.enqueue(QueueItem::Tag(7));
        // 90 deg at 180 deg/s = 0.5 s cruise + 0.1 s ramp = 0.6 s.
        let dt = Duration::from_millis(4);
        let mut t: f64 = 0.0;
        let mut prev = arm.joints()[0];
        let mut vmax: f64 = 0.0;
        while arm.completed_tag() != 7 && t < 2.0 {
            arm.step(dt);
            t += 0.004;
            let q = arm.joints()[0];
            vmax = vmax.max((q - prev) / 0.004);
            prev = q;
        }
        assert_eq!(arm.completed_tag(), 7);
        assert!((t - 0.6).abs() < 0.01, "took {t} s");
        assert!(vmax <= 180f64.to_radians() * 1.001, "peak {vmax}");
        assert!((arm.joints()[0] - target[0]).abs() < 1e-12);
        assert_eq!(arm.drain_completed_tags(), vec![7]);
        assert!(arm.motions()[0].completed);
    }

    #[test]
    fn pause_freezes_and_stop_clears() {
        let mut arm = ArmModel::new([0.0; 6]);
        arm.enqueue(ptp([1.0, 1.0, 0.0, 0.0, 0.0, 0.0], 0.5));
        arm.enqueue(QueueItem::Tag(1));
        arm.step(Duration::from_millis(100));
        arm.pause();
        let q = arm.joints();
        arm.step(Duration::from_millis(500));
        assert_eq!(arm.joints(), q);
        assert!(!arm.moving());
        arm.resume();
        arm.step(Duration::from_millis(50));
        assert_ne!(arm.joints(), q);
        arm.stop_and_clear();
        let q = arm.joints();
        arm.step(Duration::from_secs(5));
        assert_eq!(arm.joints(), q);
        assert_eq!(arm.completed_tag(), 0);
        assert_eq!(arm.tag_status(1), None);
        assert!(!arm.motions()[0].completed);
    }

    #[test]
    fn tag_on_idle_queue_completes_at_once() {
        let mut arm = ArmModel::new([0.0; 6]);
        arm.enqueue(QueueItem::Tag(3));
        assert_eq!(arm.completed_tag(), 3);
        assert_eq!(arm.tag_status(3), Some(true));
    }
}
