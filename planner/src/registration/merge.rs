//! Scan-to-model merging (ALGORITHMS.md §3.7, errata E13/E14): register a new filtered frame
//! onto the accumulated model with ICP and append **every** transformed scan point (inliers and
//! outliers); report overlap (ICP fitness) and RMSD. The first frame passes through with
//! `T = I`. Optionally the model is voxel-downsampled afterwards to bound its growth (not in the
//! thesis; the downsampled model keeps colour, drops label/instance, see `spatial::voxel`).

use super::icp::{icp, IcpParams, IcpTarget};
use crate::cloud::{Cloud, CloudFull};
use crate::outcome::{Budget, Outcome, Status};
use crate::spatial::voxel_downsample;
use nalgebra::Isometry3;

/// Parameters of [`merge_scan`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MergeParams {
    pub icp: IcpParams,
    /// Re-downsample the model to this leaf after merging (`None`: keep every point).
    pub voxel_leaf_m: Option<f32>,
}

/// What one merge did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MergeReport {
    /// `T_model_scan` applied to the scan.
    pub transform: Isometry3<f64>,
    /// Scan points with a model point closer than `max_corr_m`, over all scan points.
    pub overlap: f64,
    /// RMSD of those correspondences at `transform`.
    pub rmse_m: f64,
    pub iterations: usize,
    /// True when the model was empty (pass-through, `T = I`).
    pub first_frame: bool,
    /// Model size after the merge (and downsampling).
    pub model_points: usize,
    /// Whether the scan was appended (false only when ICP failed).
    pub merged: bool,
}

/// Merges `scan` (already near-aligned, e.g. by forward kinematics + hand-eye) into `model`,
/// starting ICP from `init`. ICP status is passed through: on `Done` or `BudgetExhausted` the
/// scan is merged with the best transform so far; on `Failed` the model is left unchanged.
/// A bounded `model` that cannot hold the merged points returns [`CloudFull`] (the model then
/// holds the points that fitted).
pub fn merge_scan(
    model: &mut Cloud,
    scan: &Cloud,
    init: &Isometry3<f64>,
    params: &MergeParams,
    budget: Budget,
) -> Result<Outcome<MergeReport>, CloudFull> {
    if model.is_empty() {
        model.extend_from(scan)?;
        downsample(model, params)?;
        return Ok(Outcome::done(
            MergeReport {
                transform: Isometry3::identity(),
                overlap: 1.0,
                rmse_m: 0.0,
                iterations: 0,
                first_frame: true,
                model_points: model.len(),
                merged: true,
            },
            0,
        ));
    }
    let target = IcpTarget::new(model.points());
    let out = icp(scan.points(), &target, init, &params.icp, budget);
    let r = out.result;
    let merged = !matches!(out.status, Status::Failed(_));
    if merged {
        let mut moved = scan.clone();
        moved.transform(&r.transform);
        model.extend_from(&moved)?;
        downsample(model, params)?;
    }
    Ok(Outcome {
        result: MergeReport {
            transform: r.transform,
            overlap: r.fitness,
            rmse_m: r.rmse_m,
            iterations: r.iterations,
            first_frame: false,
            model_points: model.len(),
            merged,
        },
        status: out.status,
        quanta_used: out.quanta_used,
    })
}

fn downsample(model: &mut Cloud, params: &MergeParams) -> Result<(), CloudFull> {
    if let Some(leaf) = params.voxel_leaf_m {
        let down = voxel_downsample(model, leaf);
        let ch = model.channels();
        model.clear();
        // The downsampled cloud has no labels/instances: drop them from the model too.
        model.set_label_channel(false);
        model.set_instance_channel(false);
        model.set_color_channel(ch.color);
        model.extend_from(&down)?;
    }
    Ok(())
}
