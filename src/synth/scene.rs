//! The scene: primitives grouped into objects, each object static or moving, with its
//! materials and lights. An object's pose is a function of time, so the scene at any
//! frame is exact and so is the motion of every surface point between frames.

use nalgebra::Vector3;

use super::movers::{Figure, RigidMover};
use super::shape::{Placement, ShapeKind};
use super::texture::{Material, Rgb};

/// One primitive of an object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Primitive {
    /// Canonical shape.
    pub kind: ShapeKind,
    /// Index into `Scene::materials`.
    pub material: u16,
    /// Index into `Scene::objects`.
    pub object: u16,
    /// When true, face `f` of the primitive uses material `material + f` (the room's
    /// floor, walls and ceiling differ).
    pub material_per_face: bool,
    /// Half extents at rest: texture coordinates are `texture_half_extents ⊙ c`, so a
    /// deforming primitive's texture stretches with it.
    pub texture_half_extents: Vector3<f64>,
}

/// How an object moves.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Motion {
    /// Never moves: one placement per primitive.
    Static(Vec<Placement>),
    /// An articulated figure (15 primitives).
    Figure(Box<Figure>),
    /// One rigid or deforming primitive on a path.
    Rigid(Box<RigidMover>),
}

/// A group of primitives that moves as one thing (rigidity is per object).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SceneObject {
    /// First primitive of the object in `Scene::primitives`.
    pub first: usize,
    /// Number of primitives.
    pub count: usize,
    /// Its motion.
    pub motion: Motion,
}

impl SceneObject {
    /// True when the object never moves.
    pub(crate) fn is_static(&self) -> bool {
        matches!(self.motion, Motion::Static(_))
    }

    /// Appends the placements of the object's primitives at `time_s` to `out`.
    pub(crate) fn placements_at(&self, time_s: f64, out: &mut Vec<Placement>) {
        match &self.motion {
            Motion::Static(p) => out.extend_from_slice(p),
            Motion::Figure(f) => f.placements_at(time_s, out),
            Motion::Rigid(r) => out.push(r.placement_at(time_s)),
        }
    }
}

/// Lights, fixed in the world: ambient, a distant "sun" and a ceiling lamp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Lighting {
    /// Ambient term.
    pub ambient: f32,
    /// Unit direction towards the distant light, world.
    pub sun_dir: Vector3<f64>,
    /// Strength of the distant light.
    pub sun: f32,
    /// Lamp position, world.
    pub lamp_pos: Vector3<f64>,
    /// Lamp strength at 1 m.
    pub lamp: f32,
    /// Colour of the light.
    pub tint: Rgb,
}

/// Primitives, materials, objects and lights of one synthetic scene.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Scene {
    /// All primitives; the room is primitive 0.
    pub primitives: Vec<Primitive>,
    /// Materials referenced by primitives.
    pub materials: Vec<Material>,
    /// Objects; object 0 is the static environment.
    pub objects: Vec<SceneObject>,
    /// Lights.
    pub lighting: Lighting,
}

/// Index of the room primitive.
pub(crate) const ROOM: usize = 0;

impl Scene {
    /// Placements of all primitives at `time_s`, in primitive order.
    pub(crate) fn placements_at(&self, time_s: f64) -> Vec<Placement> {
        let mut out = Vec::with_capacity(self.primitives.len());
        for o in &self.objects {
            o.placements_at(time_s, &mut out);
        }
        out
    }

    /// Per object: whether any of its primitives has a different placement in `b`
    /// than in `a` (placements of the same scene at two times).
    pub(crate) fn moving_objects(&self, a: &[Placement], b: &[Placement]) -> Vec<bool> {
        self.objects
            .iter()
            .map(|o| {
                !o.is_static() && a[o.first..o.first + o.count] != b[o.first..o.first + o.count]
            })
            .collect()
    }

    /// Adds a material and returns its index.
    pub(crate) fn add_material(&mut self, m: Material) -> u16 {
        self.materials.push(m);
        (self.materials.len() - 1) as u16
    }
}

/// A primitive as generators describe it, before it joins a scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Part {
    /// Canonical shape.
    pub kind: ShapeKind,
    /// Material index.
    pub material: u16,
    /// One material per face (see [`Primitive::material_per_face`]).
    pub material_per_face: bool,
    /// Placement at rest (static objects: always).
    pub placement: Placement,
}

impl Scene {
    /// An empty scene lit by `lighting`.
    pub(crate) fn new(lighting: Lighting) -> Self {
        Self {
            primitives: Vec::new(),
            materials: Vec::new(),
            objects: Vec::new(),
            lighting,
        }
    }

    /// Adds an object made of `parts` that moves by `motion` (for a static object,
    /// `Motion::Static` with the parts' placements).
    pub(crate) fn push_object(&mut self, parts: &[Part], motion: Motion) {
        let object = self.objects.len() as u16;
        let first = self.primitives.len();
        for p in parts {
            self.primitives.push(Primitive {
                kind: p.kind,
                material: p.material,
                object,
                material_per_face: p.material_per_face,
                texture_half_extents: p.placement.half_extents,
            });
        }
        self.objects.push(SceneObject {
            first,
            count: parts.len(),
            motion,
        });
    }

    /// Adds a static object.
    pub(crate) fn push_static(&mut self, parts: &[Part]) {
        let placements = parts.iter().map(|p| p.placement).collect();
        self.push_object(parts, Motion::Static(placements));
    }

    /// Material of primitive `prim` on face `face`.
    #[inline]
    pub(crate) fn material(&self, prim: usize, face: u8) -> &Material {
        let p = &self.primitives[prim];
        let idx = if p.material_per_face {
            p.material as usize + face as usize
        } else {
            p.material as usize
        };
        &self.materials[idx]
    }
}
