//! The action-video rasterizer (report Sec. 3.2, Eq. "v_t = R({p_j,t}, K_U, g_t)"): for every
//! frame, Psi -> URDF joint values -> FK link poses -> projection -> link origins drawn as discs
//! and kinematic edges as anti-aliased lines on black (or over an RGB frame in overlay mode).
//!
//! Colours: links are classified by the first movable joint above them. Links above every
//! movable joint are the base (grey); arm links take their side's colour (left blue, right
//! orange) with white joint discs; gripper links (below a gripper joint or its mimic fingers)
//! are coloured by the side's normalised opening g:
//! closed (red) for g < 0.25, transitional (yellow) for 0.25 <= g <= 0.75, open (green) for
//! g > 0.75. Edges or discs with an end behind the camera are not drawn.

use nalgebra::{Isometry3, Point3};

use crate::camera::Camera;
use crate::error::Result;
use crate::layout::{SIDE_DIM, Side, SlotTarget, UnifiedMapping, UnifiedRow};
use crate::raster::{Canvas, Rgb};
use crate::registry::Robot;
use crate::urdf_model::{Clamp, KinematicModel};

/// Opening below which a gripper counts as closed.
pub const CLOSED_BELOW: f64 = 0.25;
/// Opening above which a gripper counts as open.
pub const OPEN_ABOVE: f64 = 0.75;

/// State of a gripper for colouring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripperState {
    /// g < 0.25.
    Closed,
    /// 0.25 <= g <= 0.75.
    Transitional,
    /// g > 0.75.
    Open,
}

impl GripperState {
    /// Classifies a normalised opening.
    pub fn from_opening(g: f64) -> Self {
        if g < CLOSED_BELOW {
            GripperState::Closed
        } else if g > OPEN_ABOVE {
            GripperState::Open
        } else {
            GripperState::Transitional
        }
    }
}

/// Colours and sizes of the skeleton.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderStyle {
    /// Line width of kinematic edges (px).
    pub line_width: f32,
    /// Radius of joint discs (px).
    pub disc_radius: f32,
    /// Base links and edges.
    pub base: Rgb,
    /// Left arm edges.
    pub left_arm: Rgb,
    /// Right arm edges.
    pub right_arm: Rgb,
    /// Arm joint discs.
    pub joint: Rgb,
    /// Gripper closed.
    pub closed: Rgb,
    /// Gripper transitional.
    pub transitional: Rgb,
    /// Gripper open.
    pub open: Rgb,
}

impl RenderStyle {
    /// Default style scaled to the frame: line width = max(1, round(min(w, h) / 160)) px and
    /// disc radius = max(2, round(min(w, h) / 120)) px (3 px and 4 px at 480x640).
    pub fn for_size(width: u32, height: u32) -> Self {
        let short = width.min(height) as f32;
        Self {
            line_width: (short / 160.0).round().max(1.0),
            disc_radius: (short / 120.0).round().max(2.0),
            base: [150, 150, 150],
            left_arm: [70, 150, 255],
            right_arm: [255, 150, 50],
            joint: [255, 255, 255],
            closed: [255, 40, 40],
            transitional: [255, 215, 0],
            open: [40, 230, 60],
        }
    }

    fn gripper(&self, state: GripperState) -> Rgb {
        match state {
            GripperState::Closed => self.closed,
            GripperState::Transitional => self.transitional,
            GripperState::Open => self.open,
        }
    }
}

/// Which part of the robot a link belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// Above every movable joint.
    Base,
    /// Arm (or hand) of a side.
    Arm(Side),
    /// Gripper of a side.
    Gripper(Side),
}

fn side_of_slot(slot: usize) -> Side {
    if slot < SIDE_DIM {
        Side::Left
    } else {
        Side::Right
    }
}

/// Classifies every link by the first movable joint above it.
pub fn link_parts(model: &KinematicModel, mapping: &UnifiedMapping) -> Vec<Part> {
    (0..model.link_names().len())
        .map(|link| {
            let mut current = link;
            while let Some(joint) = model.parent_joint(current) {
                let actuated = joint.actuated.or(joint.mimic.map(|m| m.master));
                if let Some(a) = actuated {
                    let slot = mapping.joint_slots()[a];
                    let side = side_of_slot(slot);
                    return match mapping.slot(slot) {
                        Some(SlotTarget::Gripper { .. }) => Part::Gripper(side),
                        Some(SlotTarget::Joint { .. }) | None => Part::Arm(side),
                    };
                }
                current = joint.parent;
            }
            Part::Base
        })
        .collect()
}

/// Renders skeleton frames of one robot seen by one camera, reusing its buffers.
#[derive(Debug)]
pub struct SkeletonRenderer<'a> {
    model: &'a KinematicModel,
    mapping: &'a UnifiedMapping,
    camera: &'a Camera,
    style: RenderStyle,
    parts: Vec<Part>,
    edges: Vec<(usize, usize)>,
    discs: Vec<usize>,
    poses: Vec<Isometry3<f64>>,
    pixels: Vec<Option<[f32; 2]>>,
}

impl<'a> SkeletonRenderer<'a> {
    /// A renderer for a registry robot.
    pub fn new(robot: &'a Robot, camera: &'a Camera, style: RenderStyle) -> Self {
        Self::from_parts(robot.model(), robot.mapping(), camera, style)
    }

    /// A renderer from a model and its Psi.
    pub fn from_parts(
        model: &'a KinematicModel,
        mapping: &'a UnifiedMapping,
        camera: &'a Camera,
        style: RenderStyle,
    ) -> Self {
        let parts = link_parts(model, mapping);
        let edges = model.edges();
        let n_links = model.link_names().len();
        let mut has_child = vec![false; n_links];
        for &(parent, _) in &edges {
            has_child[parent] = true;
        }
        // Discs at joint positions (children of movable joints), the root and the leaves.
        let discs = (0..n_links)
            .filter(|&l| {
                let movable = model
                    .parent_joint(l)
                    .is_some_and(|j| j.actuated.is_some() || j.mimic.is_some());
                movable || !has_child[l] || l == model.root_link()
            })
            .collect();
        Self {
            model,
            mapping,
            camera,
            style,
            parts,
            edges,
            discs,
            poses: Vec::with_capacity(n_links),
            pixels: Vec::with_capacity(n_links),
        }
    }

    /// The style in use.
    pub fn style(&self) -> &RenderStyle {
        &self.style
    }

    /// Link parts (for inspection and tests).
    pub fn parts(&self) -> &[Part] {
        &self.parts
    }

    /// Kinematic edges drawn, as (parent link, child link), in drawing order.
    pub fn edges(&self) -> &[(usize, usize)] {
        &self.edges
    }

    /// Links drawn as discs, in drawing order.
    pub fn discs(&self) -> &[usize] {
        &self.discs
    }

    /// Projected link origins of the last drawn frame (None behind the camera).
    pub fn last_pixels(&self) -> &[Option<[f32; 2]>] {
        &self.pixels
    }

    /// FK and projection of every link origin for a row in URDF joint order (the geometry of
    /// one frame, without drawing); the result is [`SkeletonRenderer::last_pixels`].
    pub fn project_native(&mut self, q: &[f64]) -> Result<&[Option<[f32; 2]>]> {
        self.model.forward_into(q, &mut self.poses)?;
        let camera = self.camera;
        self.pixels.clear();
        self.pixels.extend(self.poses.iter().map(|pose| {
            let p = Point3::from(pose.translation.vector);
            camera.project_point(&p).map(|[u, v]| [u as f32, v as f32])
        }));
        Ok(&self.pixels)
    }

    /// Clears the canvas (only the pixels drawn before) and draws one frame from a row in URDF
    /// joint order.
    pub fn render_native(&mut self, q: &[f64], canvas: &mut Canvas) -> Result<()> {
        canvas.clear();
        self.draw_native(q, canvas)
    }

    /// Draws one frame over whatever the canvas holds (overlay mode).
    pub fn draw_native(&mut self, q: &[f64], canvas: &mut Canvas) -> Result<()> {
        self.project_native(q)?;
        let colour_of = |part: Part, disc: bool| -> Rgb {
            match part {
                Part::Base => self.style.base,
                Part::Arm(_) if disc => self.style.joint,
                Part::Arm(Side::Left) => self.style.left_arm,
                Part::Arm(Side::Right) => self.style.right_arm,
                Part::Gripper(side) => {
                    let g = self.mapping.opening_from_native(side, q).unwrap_or(1.0);
                    self.style.gripper(GripperState::from_opening(g))
                }
            }
        };
        for &(parent, child) in &self.edges {
            if let (Some(a), Some(b)) = (self.pixels[parent], self.pixels[child]) {
                canvas.line(
                    a,
                    b,
                    self.style.line_width,
                    colour_of(self.parts[child], false),
                );
            }
        }
        for &link in &self.discs {
            if let Some([u, v]) = self.pixels[link] {
                canvas.disc(
                    u,
                    v,
                    self.style.disc_radius,
                    colour_of(self.parts[link], true),
                );
            }
        }
        Ok(())
    }
}

/// Action rows in either layout.
#[derive(Debug, Clone, Copy)]
pub enum ActionRows<'a> {
    /// Unified 28-d rows.
    Unified(&'a [UnifiedRow]),
    /// Rows in URDF joint order.
    Native(&'a [Vec<f64>]),
}

impl ActionRows<'_> {
    /// Converts to rows in URDF joint order, checking widths, finiteness and limits.
    pub fn to_native(&self, robot: &Robot, clamp: Clamp) -> Result<Vec<Vec<f64>>> {
        match self {
            ActionRows::Unified(rows) => robot.mapping().unpack(robot.model(), rows, clamp),
            ActionRows::Native(rows) => rows
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let mut r = r.clone();
                    robot.model().check_row(i, &mut r, clamp)?;
                    Ok(r)
                })
                .collect(),
        }
    }
}

/// Renders one action-video frame per row, on black, at the camera's resolution.
pub fn render_action_video(
    robot: &Robot,
    camera: &Camera,
    rows: ActionRows<'_>,
    clamp: Clamp,
) -> Result<Vec<image::RgbImage>> {
    let native = rows.to_native(robot, clamp)?;
    let style = RenderStyle::for_size(camera.width(), camera.height());
    let mut renderer = SkeletonRenderer::new(robot, camera, style);
    let mut canvas = Canvas::new(camera.width(), camera.height())?;
    native
        .iter()
        .map(|q| {
            renderer.render_native(q, &mut canvas)?;
            Ok(canvas.to_image())
        })
        .collect()
}

/// Renders the skeleton over RGB frames (one background per row, camera-sized).
pub fn render_overlay(
    robot: &Robot,
    camera: &Camera,
    rows: ActionRows<'_>,
    backgrounds: &[image::RgbImage],
    clamp: Clamp,
) -> Result<Vec<image::RgbImage>> {
    let native = rows.to_native(robot, clamp)?;
    if backgrounds.len() != native.len() {
        return Err(crate::error::invalid(
            "backgrounds",
            format!(
                "{} backgrounds for {} action rows",
                backgrounds.len(),
                native.len()
            ),
        ));
    }
    let style = RenderStyle::for_size(camera.width(), camera.height());
    let mut renderer = SkeletonRenderer::new(robot, camera, style);
    let mut canvas = Canvas::new(camera.width(), camera.height())?;
    native
        .iter()
        .zip(backgrounds)
        .map(|(q, bg)| {
            canvas.load_background(bg.as_raw())?;
            renderer.draw_native(q, &mut canvas)?;
            Ok(canvas.to_image())
        })
        .collect()
}
