//! The software renderer of the reference world: one ray per pixel through the pinhole camera
//! (the registry camera's intrinsics and `T_cam`, OpenCV axes), intersected with analytic
//! primitives; the nearest hit wins (a per-ray depth test). Shading is Lambert + ambient under
//! one fixed directional light, with hard shadows of cubes and robot links on the table and the
//! plate, which give the world model a height cue for lifted cubes.
//!
//! Primitives: the table top (a bounded plane at z = 0; rays that miss it see a darker
//! background), cubes (axis-aligned boxes), the plate (a short capped cylinder), and the robot
//! as capsules along its kinematic edges between consecutive link origins (FK of the URDF):
//! base and arm links light grey, gripper fingers amber, so that the grasp is visible.
//! Zero-length edges, fixed edges out of the root link (mounting offsets) and edges into
//! `*tcp` frames (virtual points) are not drawn.
//!
//! Lens distortion is refused: a camera with non-zero distortion coefficients is an error
//! ([`Renderer::new`]), because the ray directions would then need an undistortion solve and
//! the bundled cameras are distortion-free.
//!
//! Any resolution: [`scale_camera`] rescales the intrinsics of a camera to another image size
//! (same field of view), as `pelican sim generate --width/--height` does.

use nalgebra::{Matrix3, Vector3};
use pelican_embodiment::render::{Part, link_parts};
use pelican_embodiment::{Camera, CameraSpec, Robot};

use crate::error::{Result, invalid};
use crate::scene::{CUBE_HALF, PLATE_HEIGHT, PLATE_RADIUS, Scene, TABLE_X, TABLE_Y};

type V3 = Vector3<f64>;

/// Capsule radius of arm links (m).
pub const ARM_RADIUS: f64 = 0.035;
/// Capsule radius of gripper links (m).
pub const FINGER_RADIUS: f64 = 0.012;

const BACKGROUND: [f32; 3] = [38.0, 40.0, 48.0];
const TABLE: [f32; 3] = [176.0, 142.0, 104.0];
const PLATE: [f32; 3] = [240.0, 240.0, 236.0];
const ARM: [f32; 3] = [222.0, 222.0, 226.0];
const BASE: [f32; 3] = [150.0, 150.0, 158.0];
const FINGER: [f32; 3] = [240.0, 165.0, 20.0];
const AMBIENT: f32 = 0.38;
const DIFFUSE: f32 = 0.62;
/// Shadowed surfaces keep the ambient term and this share of the diffuse one.
const SHADOW_KEEP: f32 = 0.3;

/// A camera rescaled to `width` x `height`: focal lengths scale with the image, and the
/// principal point keeps its place relative to the image (pixel centres at integer
/// coordinates, as in OpenCV), so the field of view and `T_cam` are unchanged.
pub fn scale_camera(camera: &Camera, width: u32, height: u32) -> Result<Camera> {
    if width == 0 || height == 0 || width > 4096 || height > 4096 {
        return Err(invalid(
            "width/height",
            format!("must be within 1..=4096, got {width}x{height}"),
        ));
    }
    let spec = camera.spec();
    let sx = f64::from(width) / f64::from(spec.width);
    let sy = f64::from(height) / f64::from(spec.height);
    let scaled = CameraSpec {
        fx: spec.fx * sx,
        fy: spec.fy * sy,
        cx: (spec.cx + 0.5) * sx - 0.5,
        cy: (spec.cy + 0.5) * sy - 0.5,
        width,
        height,
        t_cam: spec.t_cam.clone(),
        distortion: spec.distortion.clone(),
    };
    Ok(Camera::new(scaled)?)
}

#[derive(Debug, Clone, Copy)]
struct Edge {
    parent: usize,
    child: usize,
    radius: f64,
    colour: [f32; 3],
}

/// Renders [`SimState`](crate::SimState)s of one robot through one camera.
#[derive(Debug, Clone)]
pub struct Renderer {
    camera: Camera,
    robot: Robot,
    origin: V3,
    /// Unit ray direction per pixel (row-major), world frame.
    rays: Vec<V3>,
    edges: Vec<Edge>,
    light: V3,
}

/// A capsule in world coordinates, with its bounding sphere.
#[derive(Debug, Clone, Copy)]
struct Capsule {
    a: V3,
    b: V3,
    radius: f64,
    colour: [f32; 3],
    centre: V3,
    bound: f64,
    /// Conservative screen rectangle [u0, v0, u1, v1] (inclusive) of the bounding sphere.
    rect: [i32; 4],
}

/// A cube of the frame with its screen rectangle.
#[derive(Debug, Clone, Copy)]
struct CubePrim {
    centre: V3,
    colour: [f32; 3],
    rect: [i32; 4],
}

/// Primitives of one frame, with the culling data of each.
#[derive(Debug)]
struct Frame {
    capsules: Vec<Capsule>,
    cubes: Vec<CubePrim>,
    plate: Option<[f64; 2]>,
    /// Shadow discs on the table (x, y, radius) of every occluder: capsules then cubes.
    shadows: Vec<[f64; 3]>,
}

#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    normal: V3,
    colour: [f32; 3],
    /// Receives shadows (table and plate).
    receiver: bool,
}

impl Renderer {
    /// A renderer for `robot` seen through `camera` (distortion-free; see the module docs).
    pub fn new(robot: &Robot, camera: &Camera) -> Result<Self> {
        let spec = camera.spec();
        if let Some(d) = &spec.distortion
            && d.iter().any(|&k| k != 0.0)
        {
            return Err(invalid(
                "camera.distortion",
                format!("the reference-world renderer needs a distortion-free camera, got {d:?}"),
            ));
        }
        let m = &spec.t_cam;
        let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        let t = V3::new(m[3], m[7], m[11]);
        let rt = r.transpose();
        let origin = -(rt * t);
        let mut rays = Vec::with_capacity((spec.width * spec.height) as usize);
        for v in 0..spec.height {
            for u in 0..spec.width {
                let x = (f64::from(u) - spec.cx) / spec.fx;
                let y = (f64::from(v) - spec.cy) / spec.fy;
                rays.push((rt * V3::new(x, y, 1.0)).normalize());
            }
        }
        let model = robot.model();
        let parts = link_parts(model, robot.mapping());
        let root = model.root_link();
        let mut edges = Vec::new();
        for joint in model.joints() {
            let fixed = joint.kind == pelican_embodiment::urdf_model::JointKind::Fixed;
            if (fixed && joint.parent == root) || model.link_names()[joint.child].ends_with("tcp") {
                continue;
            }
            let (radius, colour) = match parts[joint.child] {
                Part::Gripper(_) => (FINGER_RADIUS, FINGER),
                Part::Arm(_) => (ARM_RADIUS, ARM),
                Part::Base => (ARM_RADIUS * 1.3, BASE),
            };
            edges.push(Edge {
                parent: joint.parent,
                child: joint.child,
                radius,
                colour,
            });
        }
        Ok(Self {
            camera: camera.clone(),
            robot: robot.clone(),
            origin,
            rays,
            edges,
            light: V3::new(0.35, 0.25, 1.0).normalize(),
        })
    }

    /// The camera rendered through.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Renders the scene with the robot at joint row `joints` (URDF joint order).
    pub fn render_parts(&self, joints: &[f64], scene: &Scene) -> Result<image::RgbImage> {
        let frame = self.frame(joints, scene)?;
        let (w, h) = (self.camera.width(), self.camera.height());
        let mut img = image::RgbImage::new(w, h);
        for (i, (px, rd)) in img.pixels_mut().zip(&self.rays).enumerate() {
            let (u, v) = ((i as u32 % w) as i32, (i as u32 / w) as i32);
            let colour = match trace(&self.origin, rd, &frame, u, v) {
                None => BACKGROUND,
                Some(hit) => self.shade(&self.origin, rd, &hit, &frame),
            };
            *px = image::Rgb(colour.map(|c| c.round().clamp(0.0, 255.0) as u8));
        }
        Ok(img)
    }

    /// Screen rectangle of a sphere: the projection of its bounding box (the whole image when
    /// the box reaches behind the camera).
    fn sphere_rect(&self, c: &V3, r: f64) -> [i32; 4] {
        let full = [
            0,
            0,
            self.camera.width() as i32,
            self.camera.height() as i32,
        ];
        let mut rect = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
        for k in 0..8 {
            let corner = c + V3::new(
                if k & 1 == 0 { -r } else { r },
                if k & 2 == 0 { -r } else { r },
                if k & 4 == 0 { -r } else { r },
            );
            let pc = self.camera.to_camera(&corner.into());
            if pc.z < 1e-3 {
                return full;
            }
            let Some([u, v]) = self.camera.project_camera_point(&pc) else {
                return full;
            };
            rect = [
                rect[0].min(u.floor() as i32 - 1),
                rect[1].min(v.floor() as i32 - 1),
                rect[2].max(u.ceil() as i32 + 1),
                rect[3].max(v.ceil() as i32 + 1),
            ];
        }
        rect
    }

    fn shadow_disc(&self, c: &V3, r: f64) -> [f64; 3] {
        let s = c - self.light * (c.z / self.light.z);
        [s.x, s.y, r / self.light.z + 0.02]
    }

    fn frame(&self, joints: &[f64], scene: &Scene) -> Result<Frame> {
        let poses = self.robot.model().forward(joints)?;
        let mut capsules = Vec::with_capacity(self.edges.len());
        let mut shadows = Vec::with_capacity(self.edges.len() + scene.cubes.len());
        for e in &self.edges {
            let a = poses[e.parent].translation.vector;
            let b = poses[e.child].translation.vector;
            if (b - a).norm() < 1e-4 {
                continue;
            }
            let centre = (a + b) * 0.5;
            let bound = (b - a).norm() * 0.5 + e.radius;
            shadows.push(self.shadow_disc(&centre, bound));
            capsules.push(Capsule {
                a,
                b,
                radius: e.radius,
                colour: e.colour,
                centre,
                bound,
                rect: self.sphere_rect(&centre, bound),
            });
        }
        let cubes = scene
            .cubes
            .iter()
            .map(|c| {
                let centre = V3::from(c.centre);
                let bound = CUBE_HALF * 3f64.sqrt();
                shadows.push(self.shadow_disc(&centre, bound));
                CubePrim {
                    centre,
                    colour: c.colour.rgb(),
                    rect: self.sphere_rect(&centre, bound),
                }
            })
            .collect();
        Ok(Frame {
            capsules,
            cubes,
            plate: scene.plate.map(|p| p.centre),
            shadows,
        })
    }

    /// Renders a state.
    pub fn render(&self, state: &crate::SimState) -> Result<image::RgbImage> {
        self.render_parts(&state.joints, &state.scene)
    }

    fn shade(&self, ro: &V3, rd: &V3, hit: &Hit, frame: &Frame) -> [f32; 3] {
        let mut n = hit.normal;
        if n.dot(rd) > 0.0 {
            n = -n;
        }
        let mut diffuse = n.dot(&self.light).max(0.0) as f32;
        if hit.receiver && diffuse > 0.0 {
            let p = ro + rd * hit.t + n * 1e-6;
            if occluded(&p, &self.light, frame) {
                diffuse *= SHADOW_KEEP;
            }
        }
        let k = AMBIENT + DIFFUSE * diffuse;
        hit.colour.map(|c| c * k)
    }
}

fn inside(rect: &[i32; 4], u: i32, v: i32) -> bool {
    u >= rect[0] && u <= rect[2] && v >= rect[1] && v <= rect[3]
}

fn consider(best: &mut Option<Hit>, h: Option<Hit>) {
    if let Some(h) = h
        && h.t > 1e-9
        && best.is_none_or(|b| h.t < b.t)
    {
        *best = Some(h);
    }
}

/// Nearest hit of the ray through pixel (u, v).
fn trace(ro: &V3, rd: &V3, frame: &Frame, u: i32, v: i32) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    consider(&mut best, table(ro, rd));
    if let Some(centre) = frame.plate {
        consider(&mut best, plate_hit(ro, rd, centre));
    }
    for cube in frame.cubes.iter().filter(|c| inside(&c.rect, u, v)) {
        let hit = box_hit(ro, rd, &cube.centre, CUBE_HALF).map(|(t, normal)| Hit {
            t,
            normal,
            colour: cube.colour,
            receiver: false,
        });
        consider(&mut best, hit);
    }
    for cap in frame.capsules.iter().filter(|c| inside(&c.rect, u, v)) {
        let limit = best.map_or(f64::INFINITY, |b| b.t);
        if !sphere_maybe(ro, rd, &cap.centre, cap.bound, limit) {
            continue;
        }
        if let Some(t) = capsule_t(ro, rd, &cap.a, &cap.b, cap.radius) {
            let p = ro + rd * t;
            let ba = cap.b - cap.a;
            let s = ((p - cap.a).dot(&ba) / ba.dot(&ba)).clamp(0.0, 1.0);
            let normal = (p - (cap.a + ba * s)) / cap.radius;
            let hit = Hit {
                t,
                normal,
                colour: cap.colour,
                receiver: false,
            };
            consider(&mut best, Some(hit));
        }
    }
    best
}

/// Whether the ray from `p` (on the table or the plate) towards the light hits a cube or a
/// robot link; occluders whose shadow disc does not cover `p` are skipped.
fn occluded(p: &V3, l: &V3, frame: &Frame) -> bool {
    let under = |k: usize| {
        let s = frame.shadows[k];
        (p.x - s[0]).powi(2) + (p.y - s[1]).powi(2) <= s[2] * s[2]
    };
    let n = frame.capsules.len();
    frame.capsules.iter().enumerate().any(|(k, cap)| {
        under(k)
            && sphere_maybe(p, l, &cap.centre, cap.bound, f64::INFINITY)
            && capsule_t(p, l, &cap.a, &cap.b, cap.radius).is_some_and(|t| t > 1e-6)
    }) || frame.cubes.iter().enumerate().any(|(k, c)| {
        under(n + k) && box_hit(p, l, &c.centre, CUBE_HALF).is_some_and(|(t, _)| t > 1e-6)
    })
}

fn table(ro: &V3, rd: &V3) -> Option<Hit> {
    if rd.z >= -1e-12 {
        return None;
    }
    let t = -ro.z / rd.z;
    let p = ro + rd * t;
    let inside = (TABLE_X.0..=TABLE_X.1).contains(&p.x) && (TABLE_Y.0..=TABLE_Y.1).contains(&p.y);
    inside.then_some(Hit {
        t,
        normal: V3::z(),
        colour: TABLE,
        receiver: true,
    })
}

fn plate_hit(ro: &V3, rd: &V3, centre: [f64; 2]) -> Option<Hit> {
    let (cx, cy) = (centre[0], centre[1]);
    let mut best: Option<(f64, V3)> = None;
    // top cap
    if rd.z.abs() > 1e-12 {
        let t = (PLATE_HEIGHT - ro.z) / rd.z;
        let p = ro + rd * t;
        if t > 0.0 && (p.x - cx).hypot(p.y - cy) <= PLATE_RADIUS {
            best = Some((t, V3::z()));
        }
    }
    // side wall
    let (ox, oy) = (ro.x - cx, ro.y - cy);
    let a = rd.x * rd.x + rd.y * rd.y;
    if a > 1e-12 {
        let b = ox * rd.x + oy * rd.y;
        let c = ox * ox + oy * oy - PLATE_RADIUS * PLATE_RADIUS;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = ro.z + rd.z * t;
            if t > 0.0 && (0.0..=PLATE_HEIGHT).contains(&z) && best.is_none_or(|(bt, _)| t < bt) {
                let p = ro + rd * t;
                best = Some((t, V3::new(p.x - cx, p.y - cy, 0.0) / PLATE_RADIUS));
            }
        }
    }
    best.map(|(t, normal)| Hit {
        t,
        normal,
        colour: PLATE,
        receiver: true,
    })
}

/// Ray vs axis-aligned cube (slab test): entry distance and face normal.
fn box_hit(ro: &V3, rd: &V3, c: &V3, half: f64) -> Option<(f64, V3)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut axis = 0;
    let mut sign = 1.0;
    for k in 0..3 {
        let (lo, hi) = (c[k] - half, c[k] + half);
        if rd[k].abs() < 1e-12 {
            if ro[k] < lo || ro[k] > hi {
                return None;
            }
            continue;
        }
        let inv = 1.0 / rd[k];
        let (mut t0, mut t1) = ((lo - ro[k]) * inv, (hi - ro[k]) * inv);
        let mut s = -1.0;
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
            s = 1.0;
        }
        if t0 > t_near {
            t_near = t0;
            axis = k;
            sign = s;
        }
        t_far = t_far.min(t1);
        if t_near > t_far {
            return None;
        }
    }
    if t_far < 0.0 || t_near <= 0.0 {
        return None;
    }
    let mut n = V3::zeros();
    n[axis] = sign;
    Some((t_near, n))
}

/// Cheap reject: can the ray hit the sphere before `limit`?
fn sphere_maybe(ro: &V3, rd: &V3, c: &V3, r: f64, limit: f64) -> bool {
    let oc = ro - c;
    let b = oc.dot(rd);
    let cc = oc.dot(&oc) - r * r;
    let h = b * b - cc;
    h >= 0.0 && -b + h.sqrt() > 0.0 && -b - h.sqrt() < limit
}

/// Ray (unit `rd`) vs capsule [a, b] of radius r: nearest positive distance.
fn capsule_t(ro: &V3, rd: &V3, pa: &V3, pb: &V3, r: f64) -> Option<f64> {
    let ba = pb - pa;
    let oa = ro - pa;
    let baba = ba.dot(&ba);
    let bard = ba.dot(rd);
    let baoa = ba.dot(&oa);
    let rdoa = rd.dot(&oa);
    let oaoa = oa.dot(&oa);
    let a = baba - bard * bard;
    let b = baba * rdoa - baoa * bard;
    let c = baba * oaoa - baoa * baoa - r * r * baba;
    if a > 1e-12 {
        let h = b * b - a * c;
        if h < 0.0 {
            return None;
        }
        let t = (-b - h.sqrt()) / a;
        let y = baoa + t * bard;
        if y > 0.0 && y < baba {
            return (t > 0.0).then_some(t);
        }
    }
    // end caps: the nearer sphere hit
    [pa, pb]
        .into_iter()
        .filter_map(|end| {
            let oc = ro - end;
            let b = rd.dot(&oc);
            let c = oc.dot(&oc) - r * r;
            let h = b * b - c;
            (h >= 0.0).then(|| -b - h.sqrt()).filter(|&t| t > 0.0)
        })
        .min_by(f64::total_cmp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_hit_from_the_side_and_the_cap() {
        let ro = V3::new(0.0, -1.0, 0.0);
        let rd = V3::new(0.0, 1.0, 0.0);
        let t = capsule_t(
            &ro,
            &rd,
            &V3::new(0.0, 0.0, -0.5),
            &V3::new(0.0, 0.0, 0.5),
            0.1,
        );
        assert!((t.unwrap() - 0.9).abs() < 1e-9);
        let ro = V3::new(0.0, 0.0, 2.0);
        let rd = V3::new(0.0, 0.0, -1.0);
        let t = capsule_t(
            &ro,
            &rd,
            &V3::new(0.0, 0.0, -0.5),
            &V3::new(0.0, 0.0, 0.5),
            0.1,
        );
        assert!((t.unwrap() - 1.4).abs() < 1e-9);
    }

    #[test]
    fn box_hit_gives_the_face_normal() {
        let (t, n) = box_hit(
            &V3::new(0.0, 0.0, 1.0),
            &V3::new(0.0, 0.0, -1.0),
            &V3::zeros(),
            0.1,
        )
        .unwrap();
        assert!((t - 0.9).abs() < 1e-12);
        assert_eq!(n, V3::z());
    }
}
