//! The static environment: a room (floor, walls, ceiling with their own materials) with
//! furniture along the walls (cabinets, shelves with items, tables with chairs and
//! clutter, sofas, pillars), wall decorations (posters, doors, windows), rugs and
//! floor clutter; plus its lights and where the camera may be. It plays the part of
//! REFRESH's reconstructed real rooms (paper section 5), with geometry and texture
//! varied enough for flow and rigidity learning.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::camera_path::CameraZone;
use super::scene::{Lighting, Part, Scene};
use super::shape::{Placement, ShapeKind};
use super::texture::{random_material, MaterialUse};

/// Room extent and the regions the rest of the generator needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Layout {
    /// Half extents of the room; its floor is at z = 0, centred on x = y = 0.
    pub room_half: Vector3<f64>,
    /// Where the camera lives and looks.
    pub camera_zone: CameraZone,
    /// Free floor for movers: `[x_min, x_max, y_min, y_max]`.
    pub free_floor: [f64; 4],
}

/// Axis-aligned footprint `[x_min, x_max, y_min, y_max]` overlap test.
fn overlaps(a: &[f64; 4], b: &[f64; 4]) -> bool {
    a[0] < b[1] && b[0] < a[1] && a[2] < b[3] && b[2] < a[3]
}

struct Builder<'a> {
    rng: &'a mut ChaCha8Rng,
    scene: &'a mut Scene,
    parts: Vec<Part>,
    footprints: Vec<[f64; 4]>,
    forbidden: [f64; 4],
    /// Surfaces things can stand on: `(footprint, height)`.
    tops: Vec<([f64; 4], f64)>,
}

impl Builder<'_> {
    fn material(&mut self, usage: MaterialUse) -> u16 {
        let m = random_material(self.rng, usage);
        self.scene.add_material(m)
    }

    fn part(&mut self, kind: ShapeKind, material: u16, placement: Placement) {
        self.parts.push(Part {
            kind,
            material,
            material_per_face: false,
            placement,
        });
    }

    fn boxed(&mut self, material: u16, center: Vector3<f64>, half: Vector3<f64>, yaw: f64) {
        let rotation = *Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix();
        self.part(
            ShapeKind::Cuboid,
            material,
            Placement {
                rotation,
                translation: center,
                half_extents: half,
            },
        );
    }

    /// Reserves a footprint if it is free; false when it collides.
    fn reserve(&mut self, fp: [f64; 4]) -> bool {
        if overlaps(&fp, &self.forbidden) || self.footprints.iter().any(|f| overlaps(f, &fp)) {
            return false;
        }
        self.footprints.push(fp);
        true
    }
}

/// A footprint centred at `c` with half sizes `hx`, `hy`.
fn footprint(c: [f64; 2], hx: f64, hy: f64) -> [f64; 4] {
    [c[0] - hx, c[0] + hx, c[1] - hy, c[1] + hy]
}

/// Builds the static environment into `scene` (as object 0, the room as primitive 0);
/// with `near`, also static furniture in front of the camera, drawn from `near` alone
/// (so the room, the lights and the camera zone are those of the same seed without).
pub(crate) fn build_environment<'a>(
    rng: &'a mut ChaCha8Rng,
    scene: &'a mut Scene,
    near: Option<&'a mut ChaCha8Rng>,
) -> Layout {
    let w: f64 = rng.random_range(3.6..8.0);
    let d = rng.random_range(4.6..9.0);
    let h = rng.random_range(2.4..3.2);
    let room_half = Vector3::new(0.5 * w, 0.5 * d, 0.5 * h);

    // Camera near the y = -d/2 wall looking into the room.
    let reach = Vector3::new(
        (0.5 * w - 1.2).clamp(0.2, 0.8),
        rng.random_range(0.2..0.5),
        0.25,
    );
    let base = Vector3::new(
        rng.random_range(-0.15 * w..0.15 * w)
            .clamp(-(0.5 * w - 0.6 - reach.x), 0.5 * w - 0.6 - reach.x),
        -0.5 * d + 0.7 + reach.y,
        rng.random_range(1.1..1.65),
    );
    let look_at = Vector3::new(
        rng.random_range(-0.2 * w..0.2 * w),
        rng.random_range(0.1 * d..0.5 * d - 0.5),
        rng.random_range(0.5..1.3),
    );
    let camera_zone = CameraZone {
        base,
        reach,
        look_at,
    };
    let margin = 0.6;
    let forbidden = [
        base.x - reach.x - margin,
        base.x + reach.x + margin,
        base.y - reach.y - margin - 1.0,
        base.y + reach.y + margin,
    ];
    let free_floor = [-0.5 * w + 0.6, 0.5 * w - 0.6, forbidden[3], 0.5 * d - 0.6];

    let mut b = Builder {
        rng,
        scene,
        parts: Vec::new(),
        footprints: Vec::new(),
        forbidden,
        tops: Vec::new(),
    };

    // Room: six materials, one per face (x-, x+, y-, y+, floor, ceiling).
    // Materials `wall .. wall + 5` are consecutive: nothing else is added in between.
    let wall = b.material(MaterialUse::Wall);
    let accent = b.rng.random_bool(0.5);
    for face in 1..6 {
        match face {
            4 => b.material(MaterialUse::Floor),
            5 => b.material(MaterialUse::Wall),
            _ if accent && b.rng.random_bool(0.4) => b.material(MaterialUse::Wall),
            _ => {
                let m = b.scene.materials[wall as usize];
                b.scene.add_material(m)
            }
        };
    }
    b.parts.push(Part {
        kind: ShapeKind::RoomInterior,
        material: wall,
        material_per_face: true,
        placement: Placement::axis_aligned(Vector3::new(0.0, 0.0, 0.5 * h), room_half),
    });

    // Furniture along the walls: (wall x/y, inward normal) and the span along it.
    let walls: [(bool, f64, f64); 4] = [
        (true, -0.5 * w, 1.0),
        (true, 0.5 * w, -1.0),
        (false, 0.5 * d, -1.0),
        (false, -0.5 * d, 1.0),
    ];
    for &(along_y, coord, inward) in &walls {
        let span = if along_y { d } else { w };
        let mut cursor = -0.5 * span + b.rng.random_range(0.0..0.8);
        while cursor < 0.5 * span - 0.4 {
            let width = b
                .rng
                .random_range(0.4..1.8_f64)
                .min(0.5 * span - cursor - 0.05);
            if width < 0.3 {
                break;
            }
            let depth = b.rng.random_range(0.3..0.62);
            let center_along = cursor + 0.5 * width;
            let center_across = coord + inward * (0.5 * depth + 0.01);
            let (c, hx, hy) = if along_y {
                ([center_across, center_along], 0.5 * depth, 0.5 * width)
            } else {
                ([center_along, center_across], 0.5 * width, 0.5 * depth)
            };
            cursor += width + b.rng.random_range(0.05..0.9);
            if !b.reserve(footprint(c, hx, hy)) {
                continue;
            }
            let kind = b.rng.random_range(0..10);
            match kind {
                5..=6 if hx.min(hy) >= 0.2 => table(&mut b, c, hx, hy, along_y),
                0..=2 | 5..=6 => cabinet(&mut b, c, hx, hy, h, along_y, inward),
                3..=4 => shelf(&mut b, c, hx, hy, h, along_y, inward),
                7 => sofa(&mut b, c, hx, hy, along_y, inward),
                8 => {
                    let m = b.material(MaterialUse::Furniture);
                    let r = 0.5 * hx.min(hy);
                    b.part(
                        ShapeKind::Cylinder,
                        m,
                        Placement::axis_aligned(
                            Vector3::new(c[0], c[1], 0.5 * h),
                            Vector3::new(r, r, 0.5 * h),
                        ),
                    );
                }
                _ => box_pile(&mut b, c, hx, hy),
            }
        }
    }

    // Wall decorations: posters, pictures, doors, windows.
    let decorations = b.rng.random_range(2..7);
    for _ in 0..decorations {
        let &(along_y, coord, inward) = &walls[b.rng.random_range(0..3)];
        let span = if along_y { d } else { w };
        let door = b.rng.random_bool(0.2);
        let (pw, ph, pz) = if door {
            (b.rng.random_range(0.8..1.0), 2.0, 1.0)
        } else {
            let ph = b.rng.random_range(0.3..1.2);
            (
                b.rng.random_range(0.3..1.5),
                ph,
                b.rng.random_range(1.0..(h - 0.3 - 0.5 * ph).max(1.1)),
            )
        };
        let along = b
            .rng
            .random_range(-0.5 * span + 0.5 * pw + 0.1..0.5 * span - 0.5 * pw - 0.1);
        let thick = b.rng.random_range(0.01..0.04);
        let across = coord + inward * (0.5 * thick + 0.002);
        let center = if along_y {
            Vector3::new(across, along, pz)
        } else {
            Vector3::new(along, across, pz)
        };
        let half = if along_y {
            Vector3::new(0.5 * thick, 0.5 * pw, 0.5 * ph)
        } else {
            Vector3::new(0.5 * pw, 0.5 * thick, 0.5 * ph)
        };
        let usage = if door {
            MaterialUse::Furniture
        } else {
            MaterialUse::Clutter
        };
        let m = b.material(usage);
        b.part(ShapeKind::Cuboid, m, Placement::axis_aligned(center, half));
    }

    // Rugs and floor clutter in the free area.
    if b.rng.random_bool(0.6) {
        let m = b.material(MaterialUse::Floor);
        let cx = b.rng.random_range(free_floor[0] + 0.5..free_floor[1] - 0.5);
        let cy = b.rng.random_range(free_floor[2] + 0.5..free_floor[3] - 0.3);
        let mut half = Vector3::new(
            b.rng.random_range(0.5..1.5),
            b.rng.random_range(0.4..1.2),
            0.004,
        );
        let yaw: f64 = b.rng.random_range(-0.4..0.4);
        // Shrink the turned rug until it lies inside the room.
        let (sn, cs) = yaw.abs().sin_cos();
        let ex = half.x * cs + half.y * sn;
        let ey = half.x * sn + half.y * cs;
        let fit = ((room_half.x - 0.05 - cx.abs()) / ex)
            .min((room_half.y - 0.05 - cy.abs()) / ey)
            .min(1.0);
        half.x *= fit.max(0.05);
        half.y *= fit.max(0.05);
        b.boxed(m, Vector3::new(cx, cy, 0.004), half, yaw);
    }
    let floor_items = b.rng.random_range(0..5);
    for _ in 0..floor_items {
        let x = if b.rng.random_bool(0.5) {
            b.rng.random_range(free_floor[0]..free_floor[0] + 0.6)
        } else {
            b.rng.random_range(free_floor[1] - 0.6..free_floor[1])
        };
        let y = b.rng.random_range(free_floor[2]..free_floor[3]);
        small_item(&mut b, [x, y], 0.0, 0.3);
    }

    // Clutter on tops of furniture.
    let tops = b.tops.clone();
    for (fp, top_z) in tops {
        let n = b.rng.random_range(0..4);
        items_on(&mut b, (fp, top_z), n, 0.12);
    }

    // A ceiling lamp.
    let lamp_pos = Vector3::new(
        b.rng.random_range(-0.3 * w..0.3 * w),
        b.rng.random_range(-0.2 * d..0.4 * d),
        h - 0.35,
    );
    let lamp_mat = {
        let mut m = random_material(b.rng, MaterialUse::Wall);
        m.color_a = [1.0, 0.97, 0.9];
        m.family = super::texture::TextureFamily::Plaster;
        b.scene.add_material(m)
    };
    b.part(
        ShapeKind::Cylinder,
        lamp_mat,
        Placement::axis_aligned(
            lamp_pos + Vector3::new(0.0, 0.0, 0.1),
            Vector3::new(0.18, 0.18, 0.06),
        ),
    );
    b.part(
        ShapeKind::Cylinder,
        lamp_mat,
        Placement::axis_aligned(
            Vector3::new(lamp_pos.x, lamp_pos.y, 0.5 * (h + lamp_pos.z + 0.16)),
            Vector3::new(0.01, 0.01, 0.5 * (h - lamp_pos.z - 0.16)),
        ),
    );

    let sun = Vector3::new(
        b.rng.random_range(-1.0..1.0),
        b.rng.random_range(-1.0..1.0),
        b.rng.random_range(0.4..1.5),
    )
    .normalize();
    let warm = b.rng.random_range(-0.08f32..0.08);
    b.scene.lighting = Lighting {
        ambient: b.rng.random_range(0.3..0.5),
        sun_dir: sun,
        sun: b.rng.random_range(0.2..0.45),
        lamp_pos,
        lamp: b.rng.random_range(0.4..1.2),
        tint: [1.0 + warm, 1.0, 1.0 - warm],
    };
    if let Some(near_rng) = near {
        let room_rng = std::mem::replace(&mut b.rng, near_rng);
        near_structure(&mut b, &camera_zone, room_half);
        b.rng = room_rng;
    }
    let parts = std::mem::take(&mut b.parts);
    scene.push_static(&parts);
    Layout {
        room_half,
        camera_zone,
        free_floor,
    }
}

/// Static furniture between the camera and the room (`Realism::near_structure`): 2-5
/// desks with chairs, low cabinets, box piles and shelves 0.8-2.5 m beyond the camera's
/// reach in the direction it looks, with things on their tops (a real desk or office
/// is seen at about 1.3 m; without these, `synth`'s static scene is at about 3 m and
/// only its movers are near).
fn near_structure(b: &mut Builder, zone: &CameraZone, room_half: Vector3<f64>) {
    let view = zone.look_at - zone.base;
    let flat = Vector3::new(view.x, view.y, 0.0);
    let forward = if flat.norm() > 1e-6 {
        flat.normalize()
    } else {
        Vector3::y()
    };
    let lateral = Vector3::new(-forward.y, forward.x, 0.0);
    let tops_before = b.tops.len();
    let wanted = b.rng.random_range(2..6);
    let mut placed = 0;
    for _ in 0..6 * wanted {
        if placed == wanted {
            break;
        }
        let distance = zone.reach.y + b.rng.random_range(0.8..2.5);
        let side = b.rng.random_range(-1.0..1.0) * (0.3 + 0.5 * distance);
        let spot = zone.base + forward * distance + lateral * side;
        let (hx, hy) = (b.rng.random_range(0.2..0.6), b.rng.random_range(0.2..0.45));
        let along_y = b.rng.random_bool(0.5);
        let c = [spot.x, spot.y];
        let inside = c[0].abs() + hx < room_half.x - 0.05 && c[1].abs() + hy < room_half.y - 0.05;
        if !inside || !b.reserve(footprint(c, hx, hy)) {
            continue;
        }
        let inward = if along_y {
            -c[0].signum()
        } else {
            -c[1].signum()
        };
        match b.rng.random_range(0..6) {
            0..=1 => table(b, c, hx.max(0.25), hy.max(0.25), along_y),
            // A room height of 1.6 m keeps the cabinet low enough to hold things.
            2 => cabinet(b, c, hx, hy, 1.6, along_y, inward),
            3..=4 => box_pile(b, c, hx, hy),
            _ => shelf(b, c, hx, hy, 2.0 * room_half.z, along_y, inward),
        }
        placed += 1;
    }
    let tops = b.tops[tops_before..].to_vec();
    for top in tops {
        let n = b.rng.random_range(1..4);
        items_on(b, top, n, 0.25);
    }
}

/// `n` small items of at most `max_size` at random spots of the top `(footprint, z)`.
fn items_on(b: &mut Builder, (fp, top_z): ([f64; 4], f64), n: usize, max_size: f64) {
    for _ in 0..n {
        let x = b
            .rng
            .random_range(fp[0] + 0.05..(fp[1] - 0.05).max(fp[0] + 0.06));
        let y = b
            .rng
            .random_range(fp[2] + 0.05..(fp[3] - 0.05).max(fp[2] + 0.06));
        small_item(b, [x, y], top_z, max_size);
    }
}

/// A pile of one to three boxes, each turned a little, inside the footprint `c ± (hx, hy)`.
fn box_pile(b: &mut Builder, c: [f64; 2], hx: f64, hy: f64) {
    let m = b.material(MaterialUse::Clutter);
    let mut z = 0.0;
    for _ in 0..b.rng.random_range(1..4) {
        let bh = b.rng.random_range(0.1..0.35);
        let twist: f64 = b.rng.random_range(-0.3..0.3);
        // Shrink the turned box until it fits its footprint.
        let (sn, cs) = twist.abs().sin_cos();
        let fit = (hx / (hx * cs + hy * sn)).min(hy / (hx * sn + hy * cs));
        let s = b.rng.random_range(0.6..1.0) * fit;
        b.boxed(
            m,
            Vector3::new(c[0], c[1], z + 0.5 * bh),
            Vector3::new(hx * s, hy * s, 0.5 * bh),
            twist,
        );
        z += bh;
    }
}

fn cabinet(
    b: &mut Builder,
    c: [f64; 2],
    hx: f64,
    hy: f64,
    room_h: f64,
    along_y: bool,
    inward: f64,
) {
    let m = b.material(MaterialUse::Furniture);
    let height = b.rng.random_range(0.45..2.1_f64).min(room_h - 0.3);
    b.boxed(
        m,
        Vector3::new(c[0], c[1], 0.5 * height),
        Vector3::new(hx, hy, 0.5 * height),
        0.0,
    );
    // Drawer fronts or doors on the front face.
    let fronts = b.rng.random_range(0..4);
    if fronts > 0 {
        let fm = b.material(MaterialUse::Furniture);
        let slot = height / fronts as f64;
        for i in 0..fronts {
            let z = (i as f64 + 0.5) * slot;
            let (center, half) = if along_y {
                (
                    Vector3::new(c[0] + inward * (hx + 0.008), c[1], z),
                    Vector3::new(0.008, hy * 0.9, 0.45 * slot),
                )
            } else {
                (
                    Vector3::new(c[0], c[1] + inward * (hy + 0.008), z),
                    Vector3::new(hx * 0.9, 0.008, 0.45 * slot),
                )
            };
            b.part(ShapeKind::Cuboid, fm, Placement::axis_aligned(center, half));
        }
    }
    if height < 1.3 {
        b.tops.push((footprint(c, hx, hy), height));
    }
}

fn shelf(b: &mut Builder, c: [f64; 2], hx: f64, hy: f64, room_h: f64, along_y: bool, inward: f64) {
    let m = b.material(MaterialUse::Furniture);
    let height = b.rng.random_range(1.2..2.2_f64).min(room_h - 0.2);
    let board = 0.02;
    // Along the wall: the long side; across: the depth.
    let (long_h, deep_h) = if along_y { (hy, hx) } else { (hx, hy) };
    let place = |along: f64, across: f64| -> [f64; 2] {
        if along_y {
            [c[0] + across, c[1] + along]
        } else {
            [c[0] + along, c[1] + across]
        }
    };
    let half = |l: f64, dd: f64, z: f64| -> Vector3<f64> {
        if along_y {
            Vector3::new(dd, l, z)
        } else {
            Vector3::new(l, dd, z)
        }
    };
    for side in [-1.0, 1.0] {
        let p = place(side * (long_h - board), 0.0);
        b.boxed(
            m,
            Vector3::new(p[0], p[1], 0.5 * height),
            half(board, deep_h, 0.5 * height),
            0.0,
        );
    }
    let back = place(0.0, -inward * (deep_h - board));
    b.boxed(
        m,
        Vector3::new(back[0], back[1], 0.5 * height),
        half(long_h, board, 0.5 * height),
        0.0,
    );
    let levels = b.rng.random_range(3..6);
    for i in 0..levels {
        let z = 0.05 + (height - 0.1) * i as f64 / (levels - 1) as f64;
        b.boxed(
            m,
            Vector3::new(c[0], c[1], z),
            half(long_h, deep_h, board),
            0.0,
        );
        if i + 1 < levels {
            // Books and boxes on the shelf.
            let gap = (height - 0.1) / (levels - 1) as f64;
            let mut along = -long_h + 0.04;
            while along < long_h - 0.08 {
                let bw = b.rng.random_range(0.03..0.2_f64).min(long_h - 0.04 - along);
                if bw < 0.02 {
                    break;
                }
                if b.rng.random_bool(0.6) {
                    let bh = b.rng.random_range(0.3..0.85) * (gap - board);
                    let bm = b.material(MaterialUse::Clutter);
                    let p = place(along + 0.5 * bw, 0.0);
                    b.boxed(
                        bm,
                        Vector3::new(p[0], p[1], z + board + 0.5 * bh),
                        half(0.5 * bw, 0.8 * deep_h, 0.5 * bh),
                        0.0,
                    );
                }
                along += bw + 0.01;
            }
        }
    }
}

fn table(b: &mut Builder, c: [f64; 2], hx: f64, hy: f64, along_y: bool) {
    let m = b.material(MaterialUse::Furniture);
    let top_z = b.rng.random_range(0.68..0.8);
    let thick = b.rng.random_range(0.025..0.05);
    b.boxed(
        m,
        Vector3::new(c[0], c[1], top_z - 0.5 * thick),
        Vector3::new(hx, hy, 0.5 * thick),
        0.0,
    );
    let round_legs = b.rng.random_bool(0.5);
    let leg = b.rng.random_range(0.02..0.04);
    for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
        let lc = Vector3::new(
            c[0] + sx * (hx - 2.0 * leg),
            c[1] + sy * (hy - 2.0 * leg),
            0.5 * (top_z - thick),
        );
        let half = Vector3::new(leg, leg, 0.5 * (top_z - thick));
        let kind = if round_legs {
            ShapeKind::Cylinder
        } else {
            ShapeKind::Cuboid
        };
        b.part(kind, m, Placement::axis_aligned(lc, half));
    }
    b.tops.push((footprint(c, hx, hy), top_z));
    // A chair in front of it, facing the table.
    if b.rng.random_bool(0.7) {
        let cm = b.material(MaterialUse::Furniture);
        let seat = 0.22;
        let (cx, cy, yaw) = if along_y {
            let s = if c[0] < 0.0 { 1.0 } else { -1.0 };
            (
                c[0] + s * (hx + 0.25),
                c[1] + b.rng.random_range(-0.3..0.3),
                0.0,
            )
        } else {
            let s = if c[1] < 0.0 { 1.0 } else { -1.0 };
            (
                c[0] + b.rng.random_range(-0.3..0.3),
                c[1] + s * (hy + 0.25),
                0.0,
            )
        };
        let fp = footprint([cx, cy], seat, seat);
        if !b.reserve(fp) {
            return;
        }
        let sz = 0.45;
        b.boxed(
            cm,
            Vector3::new(cx, cy, sz),
            Vector3::new(seat, seat, 0.025),
            yaw,
        );
        for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            b.boxed(
                cm,
                Vector3::new(
                    cx + sx * (seat - 0.03),
                    cy + sy * (seat - 0.03),
                    0.5 * (sz - 0.025),
                ),
                Vector3::new(0.018, 0.018, 0.5 * (sz - 0.025)),
                yaw,
            );
        }
        // The back rest on the side away from the table.
        let (bx, by, half) = if along_y {
            let s = if c[0] < cx { 1.0 } else { -1.0 };
            (cx + s * (seat - 0.02), cy, Vector3::new(0.02, seat, 0.22))
        } else {
            let s = if c[1] < cy { 1.0 } else { -1.0 };
            (cx, cy + s * (seat - 0.02), Vector3::new(seat, 0.02, 0.22))
        };
        b.boxed(cm, Vector3::new(bx, by, sz + 0.24), half, yaw);
    }
}

fn sofa(b: &mut Builder, c: [f64; 2], hx: f64, hy: f64, along_y: bool, inward: f64) {
    let m = b.material(MaterialUse::Furniture);
    let seat_z = 0.42;
    b.boxed(
        m,
        Vector3::new(c[0], c[1], 0.5 * seat_z),
        Vector3::new(hx, hy, 0.5 * seat_z),
        0.0,
    );
    let back = 0.1;
    let (center, half) = if along_y {
        (
            Vector3::new(c[0] - inward * (hx - back), c[1], 0.6),
            Vector3::new(back, hy, 0.2),
        )
    } else {
        (
            Vector3::new(c[0], c[1] - inward * (hy - back), 0.6),
            Vector3::new(hx, back, 0.2),
        )
    };
    b.boxed(m, center, half, 0.0);
    let arm_m = m;
    for side in [-1.0, 1.0] {
        let (center, half) = if along_y {
            (
                Vector3::new(c[0], c[1] + side * (hy - 0.08), 0.55),
                Vector3::new(hx, 0.08, 0.13),
            )
        } else {
            (
                Vector3::new(c[0] + side * (hx - 0.08), c[1], 0.55),
                Vector3::new(0.08, hy, 0.13),
            )
        };
        b.boxed(arm_m, center, half, 0.0);
    }
    // Cushions.
    if b.rng.random_bool(0.6) {
        let cm = b.material(MaterialUse::Clothing);
        let rot =
            *Rotation3::from_axis_angle(&Vector3::z_axis(), b.rng.random_range(-0.5..0.5)).matrix();
        b.part(
            ShapeKind::Ellipsoid,
            cm,
            Placement {
                rotation: rot * Matrix3::identity(),
                translation: Vector3::new(c[0], c[1], seat_z + 0.12),
                half_extents: Vector3::new(0.6 * hx.min(hy), 0.4 * hx.min(hy), 0.12),
            },
        );
    }
}

fn small_item(b: &mut Builder, c: [f64; 2], base_z: f64, max_size: f64) {
    let m = b.material(MaterialUse::Clutter);
    let s = b.rng.random_range(0.3..1.0) * max_size;
    let kind = b.rng.random_range(0..3);
    let yaw = b.rng.random_range(0.0..std::f64::consts::PI);
    match kind {
        0 => {
            let half = Vector3::new(
                0.5 * s,
                b.rng.random_range(0.2..0.5) * s,
                b.rng.random_range(0.15..0.6) * s,
            );
            b.boxed(m, Vector3::new(c[0], c[1], base_z + half.z), half, yaw);
        }
        1 => {
            let r = 0.4 * s;
            b.part(
                ShapeKind::Ellipsoid,
                m,
                Placement::axis_aligned(
                    Vector3::new(c[0], c[1], base_z + r),
                    Vector3::new(r, r, r),
                ),
            );
        }
        _ => {
            let r = b.rng.random_range(0.15..0.4) * s;
            let hh = b.rng.random_range(0.2..0.6) * s;
            b.part(
                ShapeKind::Cylinder,
                m,
                Placement::axis_aligned(
                    Vector3::new(c[0], c[1], base_z + hh),
                    Vector3::new(r, r, hh),
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::texture::Rgb;
    use rand::SeedableRng;

    fn empty_scene() -> Scene {
        let white: Rgb = [1.0; 3];
        Scene::new(Lighting {
            ambient: 0.5,
            sun_dir: Vector3::z(),
            sun: 0.5,
            lamp_pos: Vector3::zeros(),
            lamp: 0.0,
            tint: white,
        })
    }

    #[test]
    fn rooms_are_furnished_and_leave_the_camera_zone_free() {
        // Proves the environment has varied geometry (many primitives of several kinds)
        // and that no static primitive except the room comes near the camera's reach.
        for seed in 0..20 {
            let mut scene = empty_scene();
            let layout = build_environment(&mut ChaCha8Rng::seed_from_u64(seed), &mut scene, None);
            let n = scene.primitives.len();
            assert!(n >= 10, "seed {seed}: only {n} primitives");
            assert_eq!(scene.primitives[0].kind, ShapeKind::RoomInterior);
            let placements = scene.placements_at(0.0);
            let z = &layout.camera_zone;
            for p in placements.iter().skip(1) {
                // Distance between the primitive's bounding box and the camera's reach.
                let half = p.rotation.abs() * p.half_extents;
                let mut dist2 = 0.0;
                for a in 0..3 {
                    let gap =
                        ((p.translation[a] - z.base[a]).abs() - z.reach[a] - half[a]).max(0.0);
                    dist2 += gap * gap;
                }
                assert!(
                    dist2.sqrt() > 0.3,
                    "seed {seed}: clearance {}",
                    dist2.sqrt()
                );
            }
            // Everything lies inside the room (the renderer relies on it).
            for p in placements.iter().skip(1) {
                let half = p.rotation.abs() * p.half_extents;
                for a in 0..2 {
                    assert!(
                        p.translation[a].abs() + half[a] <= layout.room_half[a] + 1e-6,
                        "seed {seed}: {p:?}"
                    );
                }
                assert!(p.translation.z - half.z >= -1e-9);
                assert!(p.translation.z + half.z <= 2.0 * layout.room_half.z + 1e-9);
            }
        }
    }
}
