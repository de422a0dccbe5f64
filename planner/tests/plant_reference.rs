//! The thesis's worked numbers: Eq 6.12 tilt table (§3.14) and Table 7.8 bin anchoring (§3.9).

use nalgebra::Vector3;
use planner::plant::headon::{head_on_viewpoints, tilt_deg, HeadOnConfig};
use planner::plant::occlusion::{relevant_regions, RelevanceConfig, StemHistogram};

#[test]
fn eq_6_12_tilt_table() {
    for (h, t) in [
        (0.2, 29.4),
        (0.4, 36.8),
        (0.6, 44.2),
        (0.8, 5.0),
        (1.0, -4.0),
        (1.2, -13.0),
        (1.56, -29.2),
    ] {
        assert!(
            (tilt_deg(h) - t).abs() < 1e-9,
            "h {h}: {} vs {t}",
            tilt_deg(h)
        );
    }
    // Just above the breakpoint the empirical jump to ~14 deg.
    assert!((tilt_deg(0.6 + 1e-9) - 14.0).abs() < 1e-6);
    let v = head_on_viewpoints(&HeadOnConfig::default());
    let hs: Vec<f64> = v.iter().map(|x| x.h_m).collect();
    assert_eq!(hs.len(), 7, "0.2 .. 1.4 (1.6 > 1.56): {hs:?}");
    for x in &v {
        assert!(
            (x.t_p_hv.translation.vector - Vector3::new(0.0, -0.4, x.h_m.min(0.6))).norm() < 1e-12
        );
        // Positive tilt looks down ([E28]): optical axis (0, cos t, -sin t).
        let z = x.t_p_hv.rotation * Vector3::z();
        let t = x.tilt_deg.to_radians();
        assert!((z - Vector3::new(0.0, t.cos(), -t.sin())).norm() < 1e-12);
    }
    assert!(
        (v[0].t_p_hv.rotation * Vector3::z()).z < 0.0,
        "0.2 m: looks down"
    );
    assert!(
        (v[6].t_p_hv.rotation * Vector3::z()).z > 0.0,
        "1.4 m: capped camera looks up"
    );
}

#[test]
fn table_7_8_bin_anchoring_from_the_stem_base() {
    let z0 = 0.003_127_2;
    let w = 0.01;
    // A 0.6 m stem with 10 points per bin, except thin bins where Table 7.8 found regions:
    // bins 4..=7 (0.0431 .. 0.0831), 28..=31 (0.2831 .. 0.3231), 52 and 56.
    let nb = 60;
    let mut z = vec![z0];
    for k in 0..nb {
        let n = match k {
            4..=7 | 28..=31 => 1,
            52 | 56 => 2,
            _ => 10,
        };
        for j in 0..n {
            z.push(z0 + (k as f64 + (j as f64 + 0.5) / n as f64) * w);
        }
    }
    z.push(z0 + nb as f64 * w - 1e-7);
    let h = StemHistogram::from_z(&z, w).unwrap();
    assert_eq!(h.z0_m, z0);
    assert_eq!(h.counts.len(), nb);
    let r = h.regions();
    let got: Vec<(f64, f64)> = r.iter().map(|r| (r.lo_m, r.hi_m)).collect();
    let want = [
        (0.043127220, 0.083127216),
        (0.28312722, 0.32312721),
        (0.52312720, 0.53312725),
        (0.56312722, 0.57312721),
    ];
    assert_eq!(got.len(), 4, "{got:?}");
    for ((a, b), (c, d)) in got.iter().zip(want) {
        assert!(
            (a - c).abs() < 1e-7 && (b - d).abs() < 1e-7,
            "{a} {b} vs {c} {d}"
        );
    }
    // Relevance (§3.9, [E21]): only region 2 is used, as in the thesis.
    let rel = relevant_regions(&r, &h, &RelevanceConfig::default());
    assert_eq!(rel.len(), 1);
    assert!((rel[0].lo_m - 0.28312722).abs() < 1e-7);
    // mu - sigma with the population std ([E20]).
    let mu = z.len() as f64 / nb as f64;
    assert!((h.mean - mu).abs() < 1e-12);
}
