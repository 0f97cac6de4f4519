//! Independently moving things for a preset, placed where the camera looks (as REFRESH
//! places its humans in the free space seen from the trajectory, paper section 5):
//! walking and acting figures, flying, spinning, sliding and deforming objects, and
//! sometimes a figure that stands still (a static "mannequin", so rigidity is not a
//! matter of appearance). How many, how large and how near is set by the preset.

use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::config::SynthPreset;
use super::environment::Layout;
use super::movers::{figure_kinds, Action, Clock, Figure, RigidMover, FIGURE_PARTS};
use super::scene::{Motion, Part, Scene};
use super::shape::ShapeKind;
use super::texture::{random_material, MaterialUse};

/// How a preset populates a scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PresetParams {
    /// Number of movers, inclusive range.
    pub movers: (usize, usize),
    /// Distance of a mover's path centre from the camera, metres.
    pub distance_m: (f64, f64),
    /// Largest half size of rigid movers, metres.
    pub rigid_half_m: (f64, f64),
    /// Probability that a mover is a figure.
    pub figure_probability: f64,
    /// Mean non-rigid fraction the calibration accepts (inside the preset's bucket).
    pub accept: (f64, f64),
}

impl PresetParams {
    /// The parameters of `preset`.
    pub(crate) fn of(preset: SynthPreset) -> Self {
        match preset {
            SynthPreset::Low => Self {
                movers: (1, 2),
                distance_m: (2.6, 4.8),
                rigid_half_m: (0.06, 0.2),
                figure_probability: 0.5,
                accept: (0.01, 0.085),
            },
            SynthPreset::Mid => Self {
                movers: (2, 5),
                distance_m: (1.4, 2.7),
                rigid_half_m: (0.15, 0.35),
                figure_probability: 0.6,
                accept: (0.13, 0.36),
            },
            SynthPreset::High => Self {
                movers: (4, 7),
                distance_m: (0.8, 1.7),
                rigid_half_m: (0.3, 0.6),
                figure_probability: 0.65,
                accept: (0.44, 0.92),
            },
        }
    }
}

/// Clamps `v` into `[lo, hi]`, or to their middle when the range is empty.
fn clamp_into(v: f64, lo: f64, hi: f64) -> f64 {
    if lo > hi {
        0.5 * (lo + hi)
    } else {
        v.clamp(lo, hi)
    }
}

/// Adds the movers of `params` to `scene`.
pub(crate) fn populate(
    rng: &mut ChaCha8Rng,
    scene: &mut Scene,
    layout: &Layout,
    params: &PresetParams,
) {
    let zone = &layout.camera_zone;
    let view = zone.look_at - zone.base;
    let forward = Vector3::new(view.x, view.y, 0.0).normalize();
    let lateral = Vector3::new(-forward.y, forward.x, 0.0);
    let count = rng.random_range(params.movers.0..=params.movers.1);
    for _ in 0..count {
        let distance = rng.random_range(params.distance_m.0..params.distance_m.1);
        let side = rng.random_range(-0.35..0.35) * distance;
        let spot = zone.base + forward * distance + lateral * side;
        if rng.random_bool(params.figure_probability) {
            add_figure(rng, scene, layout, [spot.x, spot.y], lateral, forward, true);
        } else {
            add_rigid(rng, scene, layout, spot, params);
        }
    }
    if rng.random_bool(0.3) {
        // A figure that never moves.
        let distance = rng.random_range(1.5..4.5);
        let side = rng.random_range(-0.5..0.5) * distance;
        let spot = zone.base + forward * distance + lateral * side;
        add_figure(
            rng,
            scene,
            layout,
            [spot.x, spot.y],
            lateral,
            forward,
            false,
        );
    }
}

fn add_figure(
    rng: &mut ChaCha8Rng,
    scene: &mut Scene,
    layout: &Layout,
    spot: [f64; 2],
    lateral: Vector3<f64>,
    forward: Vector3<f64>,
    moving: bool,
) {
    let height_m = if rng.random_bool(0.15) {
        rng.random_range(1.0..1.4)
    } else {
        rng.random_range(1.5..1.95)
    };
    let walk = rng.random_bool(0.55);
    let action = if walk {
        Action::Walk
    } else {
        [
            Action::Wave,
            Action::JumpingJacks,
            Action::Squat,
            Action::Boxing,
            Action::Stretch,
        ][rng.random_range(0..5)]
    };
    let f = &layout.free_floor;
    let margin = 0.35;
    let center = [
        clamp_into(spot[0], f[0] + margin, f[1] - margin),
        clamp_into(spot[1], f[2] + margin, f[3] - margin),
    ];
    let path_angle = lateral.y.atan2(lateral.x) + rng.random_range(-0.4..0.4);
    let (mut ra, mut rb) = if walk {
        (rng.random_range(0.6..2.2), rng.random_range(0.1..0.6))
    } else {
        (0.0, 0.0)
    };
    // Shrink the ellipse until its bounding box fits the free floor.
    for _ in 0..20 {
        let (s, c) = path_angle.sin_cos();
        let ex = (ra * c).abs() + (rb * s).abs();
        let ey = (ra * s).abs() + (rb * c).abs();
        if center[0] - ex >= f[0]
            && center[0] + ex <= f[1]
            && center[1] - ey >= f[2]
            && center[1] + ey <= f[3]
        {
            break;
        }
        ra *= 0.8;
        rb *= 0.8;
    }
    let speed = rng.random_range(0.5..1.4);
    let mean_radius = (0.5 * (ra + rb)).max(0.05);
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let cycle_hz = match action {
        Action::Walk => speed / (0.8 * height_m),
        Action::Wave => rng.random_range(0.8..2.0),
        Action::JumpingJacks => rng.random_range(0.7..1.3),
        Action::Squat => rng.random_range(0.3..0.7),
        Action::Boxing => rng.random_range(0.8..1.6),
        Action::Stretch => rng.random_range(0.2..0.5),
    };
    let paused = rng.random_bool(0.25);
    let clock = Clock {
        offset_s: rng.random_range(0.0..30.0),
        period_s: if paused {
            rng.random_range(2.0..6.0)
        } else {
            0.0
        },
        move_fraction: rng.random_range(0.5..0.85),
    };
    let facing_camera = (-forward.y).atan2(-forward.x);
    let figure = Figure {
        height_m,
        action,
        center,
        radii: [ra, rb],
        path_angle,
        path_rate: sign * speed / mean_radius,
        heading: facing_camera + rng.random_range(-1.2..1.2),
        turn_amp: rng.random_range(0.0..0.7),
        cycle_hz,
        clock,
    };
    let shirt = scene.add_material(random_material(rng, MaterialUse::Clothing));
    let trousers = scene.add_material(random_material(rng, MaterialUse::Clothing));
    let skin = scene.add_material(random_material(rng, MaterialUse::Skin));
    let mut shoes_m = random_material(rng, MaterialUse::Furniture);
    shoes_m.color_a = [0.08, 0.07, 0.06];
    let shoes = scene.add_material(shoes_m);
    let short_sleeves = rng.random_bool(0.4);
    let forearm = if short_sleeves { skin } else { shirt };
    let materials: [u16; FIGURE_PARTS] = [
        trousers, shirt, skin, shirt, forearm, skin, shirt, forearm, skin, trousers, trousers,
        trousers, trousers, shoes, shoes,
    ];
    let mut rest = Vec::with_capacity(FIGURE_PARTS);
    figure.placements_at(0.0, &mut rest);
    let parts: Vec<Part> = figure_kinds()
        .iter()
        .zip(materials)
        .zip(&rest)
        .map(|((&kind, material), &placement)| Part {
            kind,
            material,
            material_per_face: false,
            placement,
        })
        .collect();
    if moving {
        scene.push_object(&parts, Motion::Figure(Box::new(figure)));
    } else {
        let mut frozen = Vec::with_capacity(FIGURE_PARTS);
        figure.placements_at(rng.random_range(0.0..10.0), &mut frozen);
        let parts: Vec<Part> = parts
            .iter()
            .zip(frozen)
            .map(|(p, placement)| Part { placement, ..*p })
            .collect();
        scene.push_static(&parts);
    }
}

fn random_axis(rng: &mut ChaCha8Rng) -> Unit<Vector3<f64>> {
    let z: f64 = rng.random_range(-1.0..1.0);
    let a = rng.random_range(0.0..TAU);
    let r = (1.0 - z * z).sqrt();
    Unit::new_normalize(Vector3::new(r * a.cos(), r * a.sin(), z))
}

fn add_rigid(
    rng: &mut ChaCha8Rng,
    scene: &mut Scene,
    layout: &Layout,
    spot: Vector3<f64>,
    params: &PresetParams,
) {
    let style = rng.random_range(0..10);
    let (kind, slider, deforming) = match style {
        0..=2 => (ShapeKind::Cuboid, false, false),
        3..=4 => (ShapeKind::Ellipsoid, false, false),
        5 => (ShapeKind::Cylinder, false, false),
        6..=7 => (
            [ShapeKind::Cuboid, ShapeKind::Cylinder][rng.random_range(0..2)],
            true,
            false,
        ),
        _ => (ShapeKind::Ellipsoid, false, true),
    };
    let big = rng.random_range(params.rigid_half_m.0..params.rigid_half_m.1);
    let mut half = Vector3::new(
        big,
        big * rng.random_range(0.4..1.0),
        big * rng.random_range(0.3..1.0),
    );
    if kind == ShapeKind::Ellipsoid && !deforming && rng.random_bool(0.6) {
        half = Vector3::new(big, big, big);
    }
    let room = &layout.room_half;
    let radius = half.norm();
    let z = if slider {
        half.z
    } else {
        rng.random_range((0.3 + radius).min(1.8)..1.9)
    };
    let f = &layout.free_floor;
    let mut center = Vector3::new(
        clamp_into(spot.x, f[0] + radius, f[1] - radius),
        clamp_into(spot.y, f[2] + radius, f[3] - radius),
        z,
    );
    let mut amp: Vector3<f64> = Vector3::new(
        rng.random_range(0.3..1.6),
        rng.random_range(0.05..0.6),
        if slider {
            0.0
        } else {
            rng.random_range(0.0..0.5)
        },
    );
    // Keep the path inside the free region (and under the ceiling).
    amp.x = amp.x.min(
        (center.x - f[0] - radius)
            .min(f[1] - radius - center.x)
            .max(0.0),
    );
    amp.y = amp.y.min(
        (center.y - f[2] - radius)
            .min(f[3] - radius - center.y)
            .max(0.0),
    );
    if !slider {
        let top = 2.0 * room.z - 0.1 - radius;
        center.z = center.z.min(top);
        amp.z = amp
            .z
            .min((center.z - radius - 0.05).min(top - center.z).max(0.0));
    }
    let speed = rng.random_range(0.3..1.6);
    let omega = Vector3::new(
        speed / amp.x.max(0.2) * rng.random_range(0.6..1.0),
        speed / amp.y.max(0.2) * rng.random_range(0.3..0.8),
        rng.random_range(0.5..2.5),
    );
    let paused = rng.random_bool(0.3);
    let clock = Clock {
        offset_s: rng.random_range(0.0..30.0),
        period_s: if paused {
            rng.random_range(2.0..6.0)
        } else {
            0.0
        },
        move_fraction: rng.random_range(0.4..0.8),
    };
    let base_rotation = if slider {
        Matrix3::identity()
    } else {
        *Rotation3::from_axis_angle(&random_axis(rng), rng.random_range(0.0..PI)).matrix()
    };
    let mover = RigidMover {
        kind,
        half_extents: half,
        center,
        amp,
        omega,
        phase: Vector3::new(
            rng.random_range(0.0..TAU),
            rng.random_range(0.0..TAU),
            rng.random_range(0.0..TAU),
        ),
        spin_axis: random_axis(rng),
        spin_rate: if slider {
            0.0
        } else {
            rng.random_range(0.3..4.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 }
        },
        base_rotation,
        deform_amp: if deforming {
            Vector3::new(
                rng.random_range(0.1..0.3),
                rng.random_range(0.1..0.3),
                rng.random_range(0.1..0.3),
            )
        } else {
            Vector3::zeros()
        },
        deform_omega: rng.random_range(2.0..6.0),
        heading_follows_path: slider,
        clock,
    };
    let usage = if rng.random_bool(0.5) {
        MaterialUse::Clutter
    } else {
        MaterialUse::Furniture
    };
    let material = scene.add_material(random_material(rng, usage));
    let mut rest = mover.placement_at(0.0);
    rest.half_extents = half;
    let part = Part {
        kind,
        material,
        material_per_face: false,
        placement: rest,
    };
    scene.push_object(&[part], Motion::Rigid(Box::new(mover)));
}
