//! Cloud file codecs: round trips, hand-written fixtures, the shared real data, and
//! "never panics" property tests over random and mutated inputs.

use nalgebra::Point3;
use planner::io::{
    self, read_pcd, read_ply, read_xyz, write_pcd, write_ply, write_xyz, CloudFormat, CloudIoError,
    ColumnMap, PcdFormat, PlyFormat, ReadOptions, ScalarField, INSTANCE_NONE, LABEL_NONE,
};
use planner::{Channels, Cloud};
use proptest::prelude::*;

fn sample_cloud() -> Cloud {
    let mut c = Cloud::new(Channels::ALL);
    for i in 0..50u32 {
        let f = i as f32;
        c.push_full(
            Point3::new(f * 0.013 - 0.3, (f * 0.7).sin(), 1e-3 * f * f),
            [i as u8 * 5, 255 - i as u8, (i * 3) as u8],
            (i % 7) as u8,
            i * 1000,
        )
        .unwrap();
    }
    c.labels_mut().unwrap()[3] = LABEL_NONE;
    c.instances_mut().unwrap()[4] = INSTANCE_NONE;
    c
}

fn extras(n: usize) -> Vec<ScalarField> {
    vec![ScalarField {
        name: "intensity".into(),
        values: (0..n).map(|i| i as f64 * 0.25 - 3.0).collect(),
    }]
}

fn keep() -> ReadOptions {
    ReadOptions {
        keep_extras: true,
        ..ReadOptions::default()
    }
}

#[test]
fn ply_round_trips_all_encodings_with_channels_and_extras() {
    let c = sample_cloud();
    let ex = extras(c.len());
    for fmt in [
        PlyFormat::Ascii,
        PlyFormat::BinaryLittleEndian,
        PlyFormat::BinaryBigEndian,
    ] {
        let mut buf = Vec::new();
        write_ply(&mut buf, &c, fmt, &ex).unwrap();
        let d = read_ply(&buf[..], &keep()).unwrap();
        assert_eq!(d.cloud, c, "{fmt:?}");
        assert_eq!(d.extras, ex, "{fmt:?}");
        // Extras are ignored by default.
        let d = read_ply(&buf[..], &ReadOptions::default()).unwrap();
        assert!(d.extras.is_empty());
        assert_eq!(d.cloud, c);
    }
}

#[test]
fn pcd_round_trips_ascii_and_binary() {
    let c = sample_cloud();
    let ex = extras(c.len());
    for fmt in [PcdFormat::Ascii, PcdFormat::Binary] {
        let mut buf = Vec::new();
        write_pcd(&mut buf, &c, fmt, &ex).unwrap();
        let d = read_pcd(&buf[..], &keep()).unwrap();
        assert_eq!(d.cloud, c, "{fmt:?}");
        assert_eq!(d.extras, ex, "{fmt:?}");
    }
}

#[test]
fn xyz_round_trips_through_its_name_line() {
    let c = sample_cloud();
    let mut buf = Vec::new();
    write_xyz(&mut buf, &c, &[]).unwrap();
    let d = read_xyz(&buf[..], &ReadOptions::default()).unwrap();
    assert_eq!(d.cloud, c);
}

#[test]
fn ply_double_xyz_alternative_colour_names_and_faces() {
    // Double coordinates, 'r g b' names, a float colour element before, faces after.
    let mut buf = Vec::new();
    buf.extend_from_slice(
        b"ply\r\nformat binary_big_endian 1.0\r\ncomment x\r\nelement camera 1\r\nproperty float k\r\n\
element vertex 2\r\nproperty double x\r\nproperty double y\r\nproperty double z\r\n\
property list uchar int idx\r\nproperty uchar r\r\nproperty uchar g\r\nproperty uchar b\r\n\
property float scalar_Intensity\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n",
    );
    buf.extend_from_slice(&1.5f32.to_be_bytes());
    for (i, p) in [[1.0f64, 2.0, 3.0], [-0.5, 0.25, 1e-3]].iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_be_bytes());
        }
        buf.push(2);
        buf.extend_from_slice(&7i32.to_be_bytes());
        buf.extend_from_slice(&8i32.to_be_bytes());
        buf.extend_from_slice(&[10 + i as u8, 20, 30]);
        buf.extend_from_slice(&(0.5f32 + i as f32).to_be_bytes());
    }
    buf.extend_from_slice(&[3, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 2]);
    let d = read_ply(&buf[..], &keep()).unwrap();
    assert_eq!(d.cloud.len(), 2);
    assert_eq!(d.cloud.points()[1], Point3::new(-0.5, 0.25, 1e-3));
    assert_eq!(d.cloud.colors().unwrap(), &[[10, 20, 30], [11, 20, 30]]);
    assert_eq!(d.extras[0].name, "scalar_Intensity");
    assert_eq!(d.extras[0].values, vec![0.5, 1.5]);

    let ascii = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
property float z\nproperty uchar diffuse_red\nproperty uchar diffuse_green\nproperty uchar diffuse_blue\n\
property int label\nend_header\n1 2 3 4 5 6 -1\n7 8 9 10 11 12 3\n";
    let d = read_ply(&ascii[..], &ReadOptions::default()).unwrap();
    assert_eq!(d.cloud.colors().unwrap()[1], [10, 11, 12]);
    assert_eq!(d.cloud.labels().unwrap(), &[LABEL_NONE, 3]);
}

#[test]
fn malformed_files_report_where() {
    let bad = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
property float z\nend_header\n1 2 3\n4 five 6\n";
    match read_ply(&bad[..], &ReadOptions::default()) {
        Err(CloudIoError::Text { line: 9, .. }) => {}
        other => panic!("expected a line-9 error, got {other:?}"),
    }
    let mut short = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n\
property float y\nproperty float z\nend_header\n"
        .to_vec();
    let body = short.len();
    short.extend_from_slice(&[0u8; 12 + 5]);
    match read_ply(&short[..], &ReadOptions::default()) {
        // The second vertex's y value (bytes 16..20) is cut off.
        Err(CloudIoError::Binary { offset, .. }) => assert_eq!(offset, body + 16),
        other => panic!("expected a byte-offset error, got {other:?}"),
    }
    let no_y = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float z\nend_header\n1 2\n";
    assert!(matches!(
        read_ply(&no_y[..], &ReadOptions::default()),
        Err(CloudIoError::Header { .. })
    ));
    let pcd = b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n1 2\n";
    assert!(matches!(
        read_pcd(&pcd[..], &ReadOptions::default()),
        Err(CloudIoError::Text { line: 11, .. })
    ));
    let huge = b"ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    assert!(read_ply(&huge[..], &ReadOptions::default()).is_err());
}

/// In the style of PCL's test files: normals, curvature, packed float rgb, NaN points.
const PCL_STYLE_ASCII: &str = "# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS x y z rgb normal_x normal_y normal_z curvature
SIZE 4 4 4 4 4 4 4 4
TYPE F F F F F F F F
COUNT 1 1 1 1 1 1 1 1
WIDTH 3
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS 3
DATA ascii
0.1 0.2 0.3 4.2108e+06 0 0 1 0.01
nan nan nan 4.2108e+06 nan nan nan nan
-1 -2 -3 1.6777215e+07 0.6 0.8 0 0.5
";

#[test]
fn pcd_normals_nan_points_and_packed_rgb() {
    let d = read_pcd(PCL_STYLE_ASCII.as_bytes(), &keep()).unwrap();
    assert_eq!(d.cloud.len(), 2);
    assert_eq!(d.dropped_non_finite, 1);
    let bits = 4.2108e+06f32.to_bits();
    assert_eq!(
        d.cloud.colors().unwrap()[0],
        [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]
    );
    let names: Vec<_> = d.extras.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ["normal_x", "normal_y", "normal_z", "curvature"]);
    assert_eq!(d.extras[0].values, vec![0.0, 0.6]);
    let kept = read_pcd(
        PCL_STYLE_ASCII.as_bytes(),
        &ReadOptions {
            keep_non_finite: true,
            ..keep()
        },
    )
    .unwrap();
    assert_eq!(kept.cloud.len(), 3);
    assert!(kept.cloud.points()[1].x.is_nan());
    assert!(kept.extras[3].values[1].is_nan());
}

#[test]
fn pcd_binary_compressed_uint_rgba_and_padding() {
    // Two points, fields x y z rgba(U4) _ (2 bytes padding), column-major LZF body: a literal
    // run followed by a back-reference copying the y column into z.
    let xs = [1.0f32, 2.0];
    let ys = [3.0f32, 4.0];
    let rgba = [0xFF_10_20_30u32, 0x00_40_50_60];
    let mut raw = Vec::new();
    for v in xs {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    for v in ys {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    let literal_len = raw.len(); // 16 bytes: x column and y column
    let mut lzf = vec![(literal_len - 1) as u8];
    lzf.extend_from_slice(&raw);
    // Back-reference: copy 8 bytes from distance 8 (the y column) -> z column == y column.
    // ctrl: len-2 = 6 in the top 3 bits, distance-1 = 7 -> high bits 0, low byte 7.
    lzf.push(6 << 5);
    lzf.push(7);
    let mut tail = Vec::new();
    for v in rgba {
        tail.extend_from_slice(&v.to_le_bytes());
    }
    tail.extend_from_slice(&[0xAB; 4]);
    lzf.push((tail.len() - 1) as u8);
    lzf.extend_from_slice(&tail);
    let uncompressed = 16 + 8 + 8 + 4;
    let mut f = b"VERSION 0.7\nFIELDS x y z rgba _\nSIZE 4 4 4 4 2\nTYPE F F F U U\nCOUNT 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary_compressed\n".to_vec();
    f.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
    f.extend_from_slice(&(uncompressed as u32).to_le_bytes());
    f.extend_from_slice(&lzf);
    let d = read_pcd(&f[..], &ReadOptions::default()).unwrap();
    assert_eq!(
        d.cloud.points(),
        &[Point3::new(1.0, 3.0, 3.0), Point3::new(2.0, 4.0, 4.0)]
    );
    assert_eq!(
        d.cloud.colors().unwrap(),
        &[[0x10, 0x20, 0x30], [0x40, 0x50, 0x60]]
    );
}

#[test]
fn xyz_column_maps_and_guess() {
    let txt = "# comment\n0.1 0.2 0.3 10 20 30 -1 -1 0 0 0\n0.4,0.5,0.6,40,50,60,7,1,0,0,255\n";
    let d = read_xyz(txt.as_bytes(), &ReadOptions::default()).unwrap();
    assert_eq!(d.cloud.channels(), Channels::ALL);
    assert_eq!(d.cloud.labels().unwrap(), &[LABEL_NONE, 7]);
    assert_eq!(d.cloud.instances().unwrap(), &[INSTANCE_NONE, 1]);
    let only = ReadOptions {
        columns: Some(ColumnMap {
            xyz: [2, 1, 0],
            ..ColumnMap::XYZ
        }),
        keep_extras: true,
        ..ReadOptions::default()
    };
    let d = read_xyz(txt.as_bytes(), &only).unwrap();
    assert_eq!(d.cloud.channels(), Channels::XYZ);
    assert_eq!(d.cloud.points()[0], Point3::new(0.3, 0.2, 0.1));
    assert_eq!(d.extras.len(), 8);
    assert_eq!(d.extras[0].name, "col3");
    let named = "X Y Z class\n1 2 3 4\n";
    let d = read_xyz(named.as_bytes(), &ReadOptions::default()).unwrap();
    assert_eq!(d.cloud.labels().unwrap(), &[4]);
    assert!(matches!(
        read_xyz("1 2 3\n4 5\n".as_bytes(), &ReadOptions::default()),
        Err(CloudIoError::Text { line: 2, .. })
    ));
}

#[test]
fn format_by_extension_and_sniffing() {
    use std::path::Path;
    assert_eq!(
        CloudFormat::from_path(Path::new("a.PLY")),
        Some(CloudFormat::Ply)
    );
    assert_eq!(
        CloudFormat::from_path(Path::new("a.txt")),
        Some(CloudFormat::Xyz)
    );
    assert_eq!(CloudFormat::sniff(b"ply\nformat"), Some(CloudFormat::Ply));
    assert_eq!(
        CloudFormat::sniff(PCL_STYLE_ASCII.as_bytes()),
        Some(CloudFormat::Pcd)
    );
    assert_eq!(CloudFormat::sniff(b"1 2 3\n"), Some(CloudFormat::Xyz));
    assert_eq!(CloudFormat::sniff(&[0, 159, 146, 150]), None);
    let c = sample_cloud();
    let dir = std::env::temp_dir().join(format!("core_io_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for name in ["c.ply", "c.pcd", "c.xyz"] {
        let p = dir.join(name);
        io::write_cloud_file(&p, &c).unwrap();
        assert_eq!(io::read_cloud_file(&p).unwrap(), c, "{name}");
    }
    let mut buf = Vec::new();
    write_pcd(&mut buf, &c, PcdFormat::Binary, &[]).unwrap();
    assert_eq!(
        io::read_cloud_sniffed(&buf[..], &ReadOptions::default())
            .unwrap()
            .cloud,
        c
    );
    std::fs::remove_dir_all(&dir).ok();
}

fn shared(rel: &str) -> Option<std::path::PathBuf> {
    let p =
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/")).join(rel);
    if p.exists() {
        Some(p)
    } else {
        println!("SKIP: {} not present", p.display());
        None
    }
}

#[test]
fn reads_shared_real_clouds() {
    if let Some(p) = shared("prbonn_4d_plant_registration/tomato_03-08.ply") {
        let c = io::read_cloud_file(&p).unwrap();
        assert_eq!(c.len(), 179_757);
        assert_eq!(c.channels(), Channels::XYZ);
        let (lo, hi) = c.bounds().unwrap();
        // Millimetres: a plant some tens of mm across.
        assert!(hi.z - lo.z > 10.0 && hi.z - lo.z < 1000.0, "{lo:?} {hi:?}");
    }
    if let Some(p) = shared("prbonn_4d_plant_registration/tomato_03-05.xyz") {
        let c = io::read_cloud_file(&p).unwrap();
        assert_eq!(c.len(), 24_795);
        assert_eq!(
            c.points()[0],
            Point3::new(
                "-72.50128174".parse().unwrap(),
                "-748.38763428".parse().unwrap(),
                "23.16799927".parse().unwrap()
            )
        );
    }
    if let Some(p) = shared("tomatopgt_tomato_seedling/BFS_05082025_annotated_ext.txt") {
        let c = io::read_cloud_file(&p).unwrap();
        assert_eq!(c.len(), 28_961);
        assert_eq!(c.channels(), Channels::ALL);
        assert_eq!(c.colors().unwrap()[0], [19, 24, 21]);
        let labels = c.labels().unwrap();
        assert_eq!(labels[0], LABEL_NONE);
        assert_eq!(labels[1], 0);
        for l in [3u8, 7, 9] {
            assert!(labels.contains(&l), "class {l} present");
        }
    }
}

fn valid_files() -> Vec<Vec<u8>> {
    let c = sample_cloud();
    let ex = extras(c.len());
    let mut out = Vec::new();
    for f in [
        PlyFormat::Ascii,
        PlyFormat::BinaryLittleEndian,
        PlyFormat::BinaryBigEndian,
    ] {
        let mut b = Vec::new();
        write_ply(&mut b, &c, f, &ex).unwrap();
        out.push(b);
    }
    for f in [PcdFormat::Ascii, PcdFormat::Binary] {
        let mut b = Vec::new();
        write_pcd(&mut b, &c, f, &ex).unwrap();
        out.push(b);
    }
    let mut b = Vec::new();
    write_xyz(&mut b, &c, &ex).unwrap();
    out.push(b);
    out.push(PCL_STYLE_ASCII.as_bytes().to_vec());
    out
}

fn decode_all(bytes: &[u8]) {
    for opts in [ReadOptions::default(), keep()] {
        let _ = read_ply(bytes, &opts);
        let _ = read_pcd(bytes, &opts);
        let _ = read_xyz(bytes, &opts);
        let _ = io::read_cloud_sniffed(bytes, &opts);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        decode_all(&bytes);
        let mut with_magic = b"ply\n".to_vec();
        with_magic.extend_from_slice(&bytes);
        decode_all(&with_magic);
    }

    #[test]
    fn mutated_valid_files_never_panic(
        which in 0usize..7,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0u8..3), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut f = valid_files().swap_remove(which);
        for (at, byte, kind) in edits {
            if f.is_empty() { break; }
            let i = at.index(f.len());
            match kind {
                0 => f[i] = byte,
                1 => f.insert(i, byte),
                _ => { f.remove(i); }
            }
        }
        decode_all(&f);
        let n = cut.index(f.len() + 1);
        decode_all(&f[..n]);
    }
}
