//! The simulated greenhouse row: platform, strings, tie cables, ArUco boards and one procedural
//! melon plant per slot, ray-castable through one BVH (layout in the module docs of
//! [`crate::sim`]).

use super::bvh::Bvh;
use super::config::{PlantConfig, WorldConfig};
use super::geometry::{Shape, V3};
use super::plant::{grow_plant, OrganClass, OrganPrim, PlantTruth};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// `plant` value of primitives that belong to no plant.
pub const NO_PLANT: u16 = u16::MAX;

/// Surface appearance of a primitive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Material {
    Matte,
    /// Thin surface lit from both sides (leaves).
    TwoSided,
    /// ArUco board `index` (black/white cell pattern).
    Board(u16),
}

/// Per-primitive ground truth and appearance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrimMeta {
    pub class: OrganClass,
    /// Plant index or [`NO_PLANT`].
    pub plant: u16,
    pub organ: u16,
    pub color: [u8; 3],
    pub material: Material,
}

/// A plant placed in its slot.
#[derive(Clone, Debug)]
pub struct PlantInstance {
    /// 0 = aisle side (−y of the platform, faces the UGV lane), 1 = far side.
    pub side: u8,
    pub slot: usize,
    /// Pose of the plant frame in the greenhouse frame.
    pub t_g_p: Isometry3<f64>,
    pub truth: PlantTruth,
    /// Organ primitives in `{P}` (the rendered ones, for scoring).
    pub prims_p: Vec<OrganPrim>,
    /// Marker id of this plant's board.
    pub marker_id: u32,
}

/// A registered ArUco board (ALGORITHMS.md §3.13: `id -> plant, T_M_P`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MarkerEntry {
    pub id: u32,
    pub plant: usize,
    /// Plant frame in the board frame (board origin at its centre on the top face, z out of
    /// the face = up, x/y parallel to the plant's x/y).
    pub t_m_p: Isometry3<f64>,
    pub t_g_m: Isometry3<f64>,
    pub size_m: f64,
}

/// The static world. Immutable after construction; shared by all sim devices through `Arc`.
#[derive(Clone, Debug)]
pub struct SimWorld {
    pub cfg: WorldConfig,
    bvh: Bvh,
    /// Indexed by BVH slot.
    meta: Vec<PrimMeta>,
    plants: Vec<PlantInstance>,
    markers: Vec<MarkerEntry>,
}

/// Colours (8-bit RGB) of the inanimate parts.
pub mod colors {
    pub const FOAM: [u8; 3] = [236, 236, 230];
    pub const TROUGH: [u8; 3] = [88, 92, 98];
    pub const ALU: [u8; 3] = [172, 175, 180];
    pub const STRING: [u8; 3] = [226, 221, 206];
    pub const TIE: [u8; 3] = [205, 35, 30];
    pub const FLOOR: [u8; 3] = [92, 94, 100];
    pub const BOARD_WHITE: [u8; 3] = [245, 245, 245];
    pub const BOARD_BLACK: [u8; 3] = [22, 22, 22];
}

/// Board centre `(x, y)` in `{P}`. With `board_clear_side` the board goes, as a grower would put
/// it, on the side of the stem along the row (`x = +-board_offset_p_m[0]`, same `y`) that the
/// plant's own organs hide less from the robot side: the count of clear lines of sight from the
/// board centre to 25 eye points 0.8 m away on the −y hemisphere (elevation 20–80°, azimuth
/// ±60°), ties to the configured side. Low leaves of the 4–8 cm internode plants (issue 5) can
/// otherwise lie over the board from every aisle view. The registry (`T_M_P`) follows it.
pub fn board_offset_p(cfg: &WorldConfig, prims: &[OrganPrim]) -> [f64; 2] {
    let [x0, y0] = cfg.board_offset_p_m;
    if !cfg.board_clear_side || x0 == 0.0 {
        return [x0, y0];
    }
    let clear = |x: f64| -> usize {
        let c = Vector3::new(x, y0, 0.004);
        let mut n = 0;
        for el in [20.0f64, 35.0, 50.0, 65.0, 80.0] {
            for az in [-60.0f64, -30.0, 0.0, 30.0, 60.0] {
                let (e, a) = (el.to_radians(), az.to_radians());
                let d = Vector3::new(a.sin() * e.cos(), -a.cos() * e.cos(), e.sin()) * 0.8;
                let (o, dv) = (v3(&c), v3(&d));
                n += usize::from(
                    !prims
                        .iter()
                        .any(|p| p.shape.hit(&o, &dv, 1e-4, 1.0).is_some()),
                );
            }
        }
        n
    };
    if clear(-x0) > clear(x0) {
        [-x0, y0]
    } else {
        [x0, y0]
    }
}

fn v3(p: &Vector3<f64>) -> V3 {
    V3::new(p.x as f32, p.y as f32, p.z as f32)
}

fn iso_f32(t: &Isometry3<f64>) -> Isometry3<f32> {
    t.cast::<f32>()
}

impl SimWorld {
    /// Builds the row for `seed` (each plant draws from its own ChaCha stream, so plant `i` does
    /// not depend on how many plants exist).
    pub fn new(cfg: &WorldConfig, plant_cfg: &PlantConfig, seed: u64) -> SimWorld {
        let mut shapes: Vec<Shape> = Vec::new();
        let mut meta: Vec<PrimMeta> = Vec::new();
        let push = |s: Shape, m: PrimMeta, shapes: &mut Vec<Shape>, meta: &mut Vec<PrimMeta>| {
            shapes.push(s);
            meta.push(m);
        };
        let other = |color| PrimMeta {
            class: OrganClass::Other,
            plant: NO_PLANT,
            organ: 0,
            color,
            material: Material::Matte,
        };
        let l = cfg.platform_length_m as f32;
        let hw = (cfg.platform_width_m * 0.5) as f32;
        let ft = cfg.foam_top_z_m as f32;
        let sz = cfg.shelf_z_m as f32;
        let bx = |x0: f32, y0: f32, z0: f32, x1: f32, y1: f32, z1: f32| Shape::Box {
            min: V3::new(x0, y0, z0),
            max: V3::new(x1, y1, z1),
        };
        // platform: foam top, trough, posts, top bars; the next platform across the aisle
        push(
            bx(0.0, -hw, ft - 0.04, l, hw, ft),
            other(colors::FOAM),
            &mut shapes,
            &mut meta,
        );
        push(
            bx(0.0, -hw + 0.01, 0.12, l, hw - 0.01, ft - 0.04),
            other(colors::TROUGH),
            &mut shapes,
            &mut meta,
        );
        for x in [0.0f32, l - 0.04] {
            for y in [-hw, hw - 0.04] {
                push(
                    bx(x, y, 0.0, x + 0.04, y + 0.04, sz),
                    other(colors::ALU),
                    &mut shapes,
                    &mut meta,
                );
            }
        }
        let so = cfg.string_offset_y_m as f32;
        for y in [-so, so] {
            push(
                bx(0.0, y - 0.015, sz - 0.03, l, y + 0.015, sz),
                other(colors::ALU),
                &mut shapes,
                &mut meta,
            );
        }
        let far = -hw - cfg.aisle_width_m as f32;
        push(
            bx(0.0, far - 2.0 * hw, ft - 0.04, l, far, ft),
            other(colors::FOAM),
            &mut shapes,
            &mut meta,
        );
        push(
            bx(0.0, far - 0.04, 0.0, 0.04, far, sz),
            other(colors::ALU),
            &mut shapes,
            &mut meta,
        );

        let sides = if cfg.both_sides { 2 } else { 1 };
        let n = cfg.slots_per_side.max(1);
        let mut plants = Vec::new();
        let mut markers = Vec::new();
        for side in 0..sides as u8 {
            for slot in 0..n {
                let pi = plants.len();
                let x = (slot as f64 + 0.5) * cfg.platform_length_m / n as f64;
                let (y, yaw) = if side == 0 {
                    (-cfg.string_offset_y_m, 0.0)
                } else {
                    (cfg.string_offset_y_m, std::f64::consts::PI)
                };
                let t_g_p = Isometry3::from_parts(
                    Translation3::new(x, y, cfg.foam_top_z_m),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                );
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream(pi as u64 + 1);
                let model = grow_plant(plant_cfg, &mut rng, cfg.plant_cap_m);
                let tf = iso_f32(&t_g_p);
                for p in &model.prims {
                    push(
                        p.shape.transformed(&tf),
                        PrimMeta {
                            class: p.class,
                            plant: pi as u16,
                            organ: p.organ,
                            color: p.color,
                            material: if p.class == OrganClass::Leaf {
                                Material::TwoSided
                            } else {
                                Material::Matte
                            },
                        },
                        &mut shapes,
                        &mut meta,
                    );
                }
                // string from the foam to the top bar
                let str_top = (cfg.shelf_z_m - cfg.foam_top_z_m - 0.03) as f32;
                let string = Shape::Capsule {
                    a: V3::zeros(),
                    b: V3::new(0.0, 0.0, str_top),
                    r: 0.001,
                };
                let mut sm = other(colors::STRING);
                sm.plant = pi as u16;
                push(string.transformed(&tf), sm, &mut shapes, &mut meta);
                // red tie cables clipping the stem to the string
                let mut zt = 0.18;
                let mut ti = 1u16;
                while zt < model.truth.stem_top_m - 0.05 {
                    let sp = axis_point(&model.truth, zt);
                    let mut dir = Vector3::new(sp.x, sp.y, 0.0);
                    if dir.norm() < 1e-3 {
                        dir = Vector3::x();
                    }
                    let dir = dir.normalize();
                    let a = Vector3::new(0.0, 0.0, zt) - dir * 0.005;
                    let b = sp.coords + dir * 0.009;
                    let tie = Shape::Capsule {
                        a: v3(&a),
                        b: v3(&b),
                        r: 0.0022,
                    };
                    let mut tm = other(colors::TIE);
                    tm.plant = pi as u16;
                    tm.organ = ti;
                    push(tie.transformed(&tf), tm, &mut shapes, &mut meta);
                    zt += 0.3;
                    ti += 1;
                }
                // the ArUco board lying on the foam, face up, axis-aligned with {P}
                let id = pi as u32 + 1;
                let thick = 0.0015;
                let [bx_p, by_p] = board_offset_p(cfg, &model.prims);
                let t_p_m = Isometry3::translation(bx_p, by_p, thick);
                let t_g_m = t_g_p * t_p_m;
                let h = (cfg.board_size_m * 0.5) as f32;
                let board = Shape::Box {
                    min: V3::new(-h, -h, -thick as f32),
                    max: V3::new(h, h, 0.0),
                };
                push(
                    board.transformed(&iso_f32(&t_g_m)),
                    PrimMeta {
                        class: OrganClass::Other,
                        plant: pi as u16,
                        organ: 0,
                        color: colors::BOARD_WHITE,
                        material: Material::Board(markers.len() as u16),
                    },
                    &mut shapes,
                    &mut meta,
                );
                markers.push(MarkerEntry {
                    id,
                    plant: pi,
                    t_m_p: t_p_m.inverse(),
                    t_g_m,
                    size_m: cfg.board_size_m,
                });
                plants.push(PlantInstance {
                    side,
                    slot,
                    t_g_p,
                    truth: model.truth,
                    prims_p: model.prims,
                    marker_id: id,
                });
            }
        }
        let bvh = Bvh::build(&shapes);
        let meta = (0..bvh.len() as u32)
            .map(|s| meta[bvh.original_index(s) as usize])
            .collect();
        SimWorld {
            cfg: cfg.clone(),
            bvh,
            meta,
            plants,
            markers,
        }
    }

    pub fn plants(&self) -> &[PlantInstance] {
        &self.plants
    }
    pub fn plant(&self, i: usize) -> Option<&PlantInstance> {
        self.plants.get(i)
    }
    pub fn truth(&self, i: usize) -> Option<&PlantTruth> {
        self.plants.get(i).map(|p| &p.truth)
    }
    pub fn markers(&self) -> &[MarkerEntry] {
        &self.markers
    }
    pub fn marker(&self, id: u32) -> Option<&MarkerEntry> {
        self.markers.iter().find(|m| m.id == id)
    }
    pub fn primitive_count(&self) -> usize {
        self.bvh.len()
    }

    /// Closest hit of the ray `o + t d` (`{G}`), `t` in `(t_min, t_max)`: `(t, slot)`. The
    /// floor (z = 0) is part of the scene.
    #[inline]
    pub fn cast(&self, o: &V3, d: &V3, t_min: f32, t_max: f32) -> Option<(f32, u32)> {
        let hit = self.bvh.hit(o, d, t_min, t_max);
        let floor = if d.z < 0.0 {
            let t = -o.z / d.z;
            (t > t_min && t < hit.map_or(t_max, |h| h.0)).then_some((t, FLOOR_SLOT))
        } else {
            None
        };
        floor.or(hit)
    }

    /// Number of primitive slots (excluding the floor).
    pub fn slot_count(&self) -> usize {
        self.bvh.len()
    }

    /// Primitive of a slot (not the floor).
    pub fn shape(&self, slot: u32) -> &Shape {
        self.bvh.shape(slot)
    }

    /// Metadata of a slot returned by [`Self::cast`].
    #[inline]
    pub fn meta(&self, slot: u32) -> PrimMeta {
        if slot == FLOOR_SLOT {
            PrimMeta {
                class: OrganClass::Other,
                plant: NO_PLANT,
                organ: 0,
                color: colors::FLOOR,
                material: Material::Matte,
            }
        } else {
            self.meta[slot as usize]
        }
    }

    /// Outward normal at the hit point `p` of `slot`.
    #[inline]
    pub fn normal(&self, slot: u32, p: &V3) -> V3 {
        if slot == FLOOR_SLOT {
            V3::z()
        } else {
            self.bvh.shape(slot).normal_at(p)
        }
    }

    /// Colour of a board at a hit point: the board is one ArUco marker of OpenCV's
    /// `DICT_4X4_50` ([`BOARD_DICTIONARY`]: 6 x 6 cells, black border, inner 4 x 4 bits of
    /// its id; ids past the dictionary wrap), printed on the top face as `hal::aruco` reads it
    /// — `{M}` at the centre, the marker's top row at +y, its left column at -x, seen from +z;
    /// the board's edges are white. So a camera
    /// image of the world can be decoded by a real ArUco detector (`hal::aruco`), not only by
    /// the simulated detector's noise model.
    pub fn board_color(&self, board: u16, p_g: &V3) -> [u8; 3] {
        let m = &self.markers[board as usize];
        let pm =
            m.t_g_m
                .inverse_transform_point(&Point3::new(p_g.x as f64, p_g.y as f64, p_g.z as f64));
        // the print is on the top face (z = 0 of {M}); the board's edges are its white stock
        // (a black edge would widen the marker's border in oblique views and bias its pose)
        if pm.z < -1e-4 {
            return colors::BOARD_WHITE;
        }
        let cell = m.size_m / 6.0;
        let col = (((pm.x + m.size_m * 0.5) / cell).floor() as i64).clamp(0, 5) as usize;
        let row = (((m.size_m * 0.5 - pm.y) / cell).floor() as i64).clamp(0, 5) as usize;
        let dict = board_dictionary();
        let id = m.id % dict.codes.len() as u32;
        if dict.cell_white(id, row, col) {
            colors::BOARD_WHITE
        } else {
            colors::BOARD_BLACK
        }
    }
}

/// The ArUco dictionary the simulated boards are printed from.
pub const BOARD_DICTIONARY: &str = "DICT_4X4_50";

fn board_dictionary() -> &'static crate::aruco::Dictionary {
    static DICT: std::sync::OnceLock<crate::aruco::Dictionary> = std::sync::OnceLock::new();
    DICT.get_or_init(|| {
        crate::aruco::Dictionary::predefined(BOARD_DICTIONARY).expect("built-in dictionary")
    })
}

/// Pseudo slot for the floor plane.
pub const FLOOR_SLOT: u32 = u32::MAX - 1;

/// Stem axis point at height `z` (linear interpolation of the polyline).
pub fn axis_point(t: &PlantTruth, z: f64) -> Point3<f64> {
    let ax = &t.stem_axis_p;
    for w in ax.windows(2) {
        if z <= w[1].z {
            let f = ((z - w[0].z) / (w[1].z - w[0].z)).clamp(0.0, 1.0);
            return w[0] + (w[1] - w[0]) * f;
        }
    }
    *ax.last().unwrap_or(&Point3::origin())
}
