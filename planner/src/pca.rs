//! PCA of a point set (ALGORITHMS.md §3.5): mean, covariance (1/N), eigenpairs sorted by
//! decreasing eigenvalue. Eigenvector signs are arbitrary.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

/// Result of [`pca`]: `axes[k]` is the k-th principal direction (unit), `values[k]` its variance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pca {
    pub mean: Point3<f64>,
    pub values: [f64; 3],
    pub axes: [Vector3<f64>; 3],
}

/// PCA over `points`; `None` for fewer than 2 points. (N >= 3 non-collinear for a full frame.)
pub fn pca<'a, I>(points: I) -> Option<Pca>
where
    I: IntoIterator<Item = &'a Point3<f32>>,
    I::IntoIter: Clone,
{
    let (mean, cov) = mean_covariance(points)?;
    Some(pca_of_covariance(Point3::from(mean), &cov))
}

/// `pca(points)?.values`, bit for bit (the same mean and covariance; the eigenvalues of
/// nalgebra's decomposition without its eigenvectors, which do not feed back into them), without
/// computing the axes.
pub fn pca_values<'a, I>(points: I) -> Option<[f64; 3]>
where
    I: IntoIterator<Item = &'a Point3<f32>>,
    I::IntoIter: Clone,
{
    let (_, cov) = mean_covariance(points)?;
    let e = cov.symmetric_eigenvalues();
    let mut v = [e[0], e[1], e[2]];
    // Descending; `pca_of_covariance` sorts indices with the same comparison, and equal keys
    // are equal values.
    v.sort_by(|a, b| b.total_cmp(a));
    Some(v.map(|x| x.max(0.0)))
}

/// Mean and covariance (1/N) of [`pca`]; `None` for fewer than 2 points.
fn mean_covariance<'a, I>(points: I) -> Option<(Vector3<f64>, Matrix3<f64>)>
where
    I: IntoIterator<Item = &'a Point3<f32>>,
    I::IntoIter: Clone,
{
    let it = points.into_iter();
    let mut n = 0usize;
    let mut sum = Vector3::<f64>::zeros();
    for p in it.clone() {
        sum += Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        n += 1;
    }
    if n < 2 {
        return None;
    }
    let mean = sum / n as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for p in it {
        let d = Vector3::new(p.x as f64, p.y as f64, p.z as f64) - mean;
        cov += d * d.transpose();
    }
    cov /= n as f64;
    Some((mean, cov))
}

/// Sorted symmetric eigendecomposition of a 3x3 covariance matrix.
pub fn pca_of_covariance(mean: Point3<f64>, cov: &Matrix3<f64>) -> Pca {
    let eig = SymmetricEigen::new(*cov);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let axes = idx.map(|k| eig.eigenvectors.column(k).into_owned().normalize());
    let values = idx.map(|k| eig.eigenvalues[k].max(0.0));
    Pca { mean, values, axes }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_along_z_has_first_axis_z() {
        let pts: Vec<Point3<f32>> = (0..100)
            .map(|i| Point3::new(0.001 * (i % 3) as f32, 0.0, i as f32 * 0.01))
            .collect();
        let r = pca(&pts).unwrap();
        assert!(r.axes[0].z.abs() > 0.999);
        assert!(r.values[0] >= r.values[1] && r.values[1] >= r.values[2]);
        assert!(pca(&pts[..1]).is_none());
    }

    /// `pca_values` is `pca(..).values` bit for bit (random, degenerate and duplicate sets).
    #[test]
    fn values_only_equal_full_decomposition() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..20_000 {
            let n = rng.gen_range(0..40);
            let s = [1e-3f32, 1.0, 0.02][case % 3];
            let mut pts: Vec<Point3<f32>> = (0..n)
                .map(|_| {
                    Point3::new(
                        rng.gen_range(-s..s) + 0.3,
                        rng.gen_range(-s..s) * [1.0, 0.05, 0.0][case % 3],
                        rng.gen_range(-s..s) - 1.2,
                    )
                })
                .collect();
            if case % 7 == 0 && n > 2 {
                pts[1] = pts[0];
            }
            assert_eq!(pca_values(&pts), pca(&pts).map(|p| p.values), "case {case}");
        }
    }
}
