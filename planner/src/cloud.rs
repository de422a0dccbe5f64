//! The one point-cloud type of the product.
//!
//! Positions are `f32` (metres); optional per-point channels (colour, organ label, instance id)
//! are either absent or exactly as long as the positions. A cloud may be *bounded*: made once
//! with a fixed capacity so that the control process can preallocate it, refill it and
//! `clear()` it without ever allocating again (ARCHITECTURE.md, "every buffer is made at start-up").
//! Transforms are applied in `f64` (ALGORITHMS.md §1.1).

use nalgebra::{Isometry3, Point3};

/// Which optional per-point channels a cloud carries.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Channels {
    pub color: bool,
    pub label: bool,
    pub instance: bool,
}

impl Channels {
    pub const XYZ: Channels = Channels {
        color: false,
        label: false,
        instance: false,
    };
    pub const XYZ_RGB: Channels = Channels {
        color: true,
        label: false,
        instance: false,
    };
    pub const ALL: Channels = Channels {
        color: true,
        label: true,
        instance: true,
    };
}

/// A bounded cloud is full: the point was not added.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("cloud is full (capacity {capacity} points)")]
pub struct CloudFull {
    pub capacity: usize,
}

/// A point cloud: positions plus optional colour / label / instance channels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Cloud {
    points: Vec<Point3<f32>>,
    colors: Option<Vec<[u8; 3]>>,
    labels: Option<Vec<u8>>,
    instances: Option<Vec<u32>>,
    /// `Some(n)`: never holds more than `n` points and never reallocates.
    limit: Option<usize>,
}

impl Cloud {
    /// An empty, growable cloud with the given channels.
    pub fn new(channels: Channels) -> Self {
        Cloud {
            points: Vec::new(),
            colors: channels.color.then(Vec::new),
            labels: channels.label.then(Vec::new),
            instances: channels.instance.then(Vec::new),
            limit: None,
        }
    }

    /// A bounded cloud: all storage for `capacity` points is allocated now, and pushes beyond it
    /// fail with [`CloudFull`] instead of allocating.
    pub fn bounded(capacity: usize, channels: Channels) -> Self {
        Cloud {
            points: Vec::with_capacity(capacity),
            colors: channels.color.then(|| Vec::with_capacity(capacity)),
            labels: channels.label.then(|| Vec::with_capacity(capacity)),
            instances: channels.instance.then(|| Vec::with_capacity(capacity)),
            limit: Some(capacity),
        }
    }

    /// A growable XYZ cloud from positions.
    pub fn from_points(points: Vec<Point3<f32>>) -> Self {
        Cloud {
            points,
            ..Cloud::new(Channels::XYZ)
        }
    }

    /// A growable XYZRGB cloud. Panics if the lengths differ (programming error).
    pub fn from_points_colors(points: Vec<Point3<f32>>, colors: Vec<[u8; 3]>) -> Self {
        assert_eq!(points.len(), colors.len(), "colour channel length");
        Cloud {
            points,
            colors: Some(colors),
            ..Cloud::new(Channels::XYZ)
        }
    }

    pub fn channels(&self) -> Channels {
        Channels {
            color: self.colors.is_some(),
            label: self.labels.is_some(),
            instance: self.instances.is_some(),
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
    /// Maximum number of points of a bounded cloud (`None` = growable).
    pub fn limit(&self) -> Option<usize> {
        self.limit
    }

    /// Reserves room for `additional` more points (growable clouds only; a bounded cloud already
    /// holds its full capacity and never reallocates).
    pub fn reserve(&mut self, additional: usize) {
        if self.limit.is_some() {
            return;
        }
        self.points.reserve(additional);
        if let Some(c) = &mut self.colors {
            c.reserve(additional);
        }
        if let Some(l) = &mut self.labels {
            l.reserve(additional);
        }
        if let Some(i) = &mut self.instances {
            i.reserve(additional);
        }
    }

    /// Removes every point; keeps capacity and channels (no deallocation).
    pub fn clear(&mut self) {
        self.points.clear();
        if let Some(c) = &mut self.colors {
            c.clear();
        }
        if let Some(l) = &mut self.labels {
            l.clear();
        }
        if let Some(i) = &mut self.instances {
            i.clear();
        }
    }

    /// Keeps the first `n` points.
    pub fn truncate(&mut self, n: usize) {
        self.points.truncate(n);
        if let Some(c) = &mut self.colors {
            c.truncate(n);
        }
        if let Some(l) = &mut self.labels {
            l.truncate(n);
        }
        if let Some(i) = &mut self.instances {
            i.truncate(n);
        }
    }

    fn check_room(&self) -> Result<(), CloudFull> {
        match self.limit {
            Some(cap) if self.points.len() >= cap => Err(CloudFull { capacity: cap }),
            _ => Ok(()),
        }
    }

    /// Appends a point; enabled channels get defaults (black, label 0, instance 0).
    pub fn push(&mut self, p: Point3<f32>) -> Result<(), CloudFull> {
        self.push_full(p, [0, 0, 0], 0, 0)
    }

    /// Appends a point with colour (ignored when the cloud has no colour channel).
    pub fn push_rgb(&mut self, p: Point3<f32>, rgb: [u8; 3]) -> Result<(), CloudFull> {
        self.push_full(p, rgb, 0, 0)
    }

    /// Appends a point with every channel value (values of absent channels are ignored).
    pub fn push_full(
        &mut self,
        p: Point3<f32>,
        rgb: [u8; 3],
        label: u8,
        instance: u32,
    ) -> Result<(), CloudFull> {
        self.check_room()?;
        self.points.push(p);
        if let Some(c) = &mut self.colors {
            c.push(rgb);
        }
        if let Some(l) = &mut self.labels {
            l.push(label);
        }
        if let Some(i) = &mut self.instances {
            i.push(instance);
        }
        Ok(())
    }

    /// Appends point `i` of `other` (channels this cloud lacks are dropped, missing ones defaulted).
    pub fn push_from(&mut self, other: &Cloud, i: usize) -> Result<(), CloudFull> {
        self.push_full(
            other.points[i],
            other.colors.as_ref().map_or([0, 0, 0], |c| c[i]),
            other.labels.as_ref().map_or(0, |l| l[i]),
            other.instances.as_ref().map_or(0, |n| n[i]),
        )
    }

    /// A new growable cloud with the points at `indices` (same channels).
    pub fn select(&self, indices: &[usize]) -> Cloud {
        let mut out = Cloud::new(self.channels());
        out.points.reserve(indices.len());
        for &i in indices {
            // Growable: cannot be full.
            let _ = out.push_from(self, i);
        }
        out
    }

    /// Appends every point of `other`. On a bounded cloud, stops at capacity and reports it.
    pub fn extend_from(&mut self, other: &Cloud) -> Result<(), CloudFull> {
        for i in 0..other.len() {
            self.push_from(other, i)?;
        }
        Ok(())
    }

    /// Sets or removes the colour channel (new values black).
    pub fn set_color_channel(&mut self, on: bool) {
        self.colors = on.then(|| {
            self.colors
                .take()
                .unwrap_or_else(|| vec![[0; 3]; self.points.len()])
        });
    }
    /// Sets or removes the label channel (new values 0).
    pub fn set_label_channel(&mut self, on: bool) {
        self.labels = on.then(|| {
            self.labels
                .take()
                .unwrap_or_else(|| vec![0; self.points.len()])
        });
    }
    /// Sets or removes the instance channel (new values 0).
    pub fn set_instance_channel(&mut self, on: bool) {
        self.instances = on.then(|| {
            self.instances
                .take()
                .unwrap_or_else(|| vec![0; self.points.len()])
        });
    }

    pub fn points(&self) -> &[Point3<f32>] {
        &self.points
    }
    pub fn points_mut(&mut self) -> &mut [Point3<f32>] {
        &mut self.points
    }
    pub fn colors(&self) -> Option<&[[u8; 3]]> {
        self.colors.as_deref()
    }
    pub fn colors_mut(&mut self) -> Option<&mut [[u8; 3]]> {
        self.colors.as_deref_mut()
    }
    pub fn labels(&self) -> Option<&[u8]> {
        self.labels.as_deref()
    }
    pub fn labels_mut(&mut self) -> Option<&mut [u8]> {
        self.labels.as_deref_mut()
    }
    pub fn instances(&self) -> Option<&[u32]> {
        self.instances.as_deref()
    }
    pub fn instances_mut(&mut self) -> Option<&mut [u32]> {
        self.instances.as_deref_mut()
    }

    /// Lets a producer (camera driver) write up to `limit` points straight into the storage
    /// without allocating: `fill(points, colors)` gets slices of the full capacity (colours empty
    /// when the cloud has none) and returns how many it wrote. Labels/instances are zeroed.
    /// Growable clouds offer `max_points` slots (allocating them once).
    pub fn fill_with<F>(&mut self, max_points: usize, fill: F) -> usize
    where
        F: FnOnce(&mut [Point3<f32>], &mut [[u8; 3]]) -> usize,
    {
        let n_max = self.limit.map_or(max_points, |cap| cap.min(max_points));
        self.points.resize(n_max, Point3::origin());
        let mut no_colors: [[u8; 3]; 0] = [];
        let written = match &mut self.colors {
            Some(c) => {
                c.resize(n_max, [0; 3]);
                fill(&mut self.points, c)
            }
            None => fill(&mut self.points, &mut no_colors),
        }
        .min(n_max);
        if let Some(l) = &mut self.labels {
            l.clear();
            l.resize(n_max, 0);
        }
        if let Some(i) = &mut self.instances {
            i.clear();
            i.resize(n_max, 0);
        }
        self.truncate(written);
        written
    }

    /// Applies `T` (f64) to every point in place: `p <- T * p`.
    pub fn transform(&mut self, t: &Isometry3<f64>) {
        for p in &mut self.points {
            let q = t * Point3::new(p.x as f64, p.y as f64, p.z as f64);
            *p = Point3::new(q.x as f32, q.y as f32, q.z as f32);
        }
    }

    /// Drops points with a non-finite coordinate, keeping channels aligned (order preserved).
    /// Returns how many were removed.
    pub fn remove_non_finite(&mut self) -> usize {
        self.retain(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
    }

    /// Keeps points for which `keep` is true (order preserved, no allocation). Returns removed count.
    pub fn retain<F: FnMut(&Point3<f32>) -> bool>(&mut self, mut keep: F) -> usize {
        let n = self.points.len();
        let mut w = 0;
        for r in 0..n {
            if keep(&self.points[r]) {
                self.points[w] = self.points[r];
                if let Some(c) = &mut self.colors {
                    c[w] = c[r];
                }
                if let Some(l) = &mut self.labels {
                    l[w] = l[r];
                }
                if let Some(i) = &mut self.instances {
                    i[w] = i[r];
                }
                w += 1;
            }
        }
        self.truncate(w);
        n - w
    }

    /// Axis-aligned bounds `(min, max)`; `None` for an empty cloud.
    pub fn bounds(&self) -> Option<(Point3<f32>, Point3<f32>)> {
        let first = *self.points.first()?;
        let mut lo = first;
        let mut hi = first;
        for p in &self.points {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        Some((lo, hi))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounded_cloud_never_grows_and_clear_keeps_capacity() {
        let mut c = Cloud::bounded(3, Channels::XYZ_RGB);
        let cap = c.points.capacity();
        for i in 0..3 {
            c.push_rgb(Point3::new(i as f32, 0.0, 0.0), [1, 2, 3])
                .unwrap();
        }
        assert_eq!(c.push(Point3::origin()), Err(CloudFull { capacity: 3 }));
        c.clear();
        assert!(c.is_empty());
        assert_eq!(c.points.capacity(), cap);
        assert_eq!(c.channels(), Channels::XYZ_RGB);
    }

    #[test]
    fn fill_with_respects_limit_and_truncates() {
        let mut c = Cloud::bounded(4, Channels::XYZ_RGB);
        let n = c.fill_with(10, |p, rgb| {
            assert_eq!(p.len(), 4);
            assert_eq!(rgb.len(), 4);
            p[0] = Point3::new(1.0, 2.0, 3.0);
            rgb[0] = [9, 9, 9];
            1
        });
        assert_eq!(n, 1);
        assert_eq!(c.len(), 1);
        assert_eq!(c.colors().unwrap()[0], [9, 9, 9]);
    }

    #[test]
    fn retain_keeps_channels_aligned() {
        let mut c = Cloud::new(Channels::ALL);
        c.push_full(Point3::new(f32::NAN, 0.0, 0.0), [1, 1, 1], 1, 1)
            .unwrap();
        c.push_full(Point3::new(1.0, 0.0, 0.0), [2, 2, 2], 2, 2)
            .unwrap();
        assert_eq!(c.remove_non_finite(), 1);
        assert_eq!(c.labels().unwrap(), &[2]);
        assert_eq!(c.instances().unwrap(), &[2]);
        assert_eq!(c.colors().unwrap(), &[[2, 2, 2]]);
    }
}
