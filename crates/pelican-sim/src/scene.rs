//! The tabletop scene: a table top plane at z = 0 in the robot base frame, coloured cubes and
//! an optional plate. Cubes never rotate (the scripted grasps are top-down with a fixed yaw and
//! the world has no contact dynamics), so they are axis-aligned boxes, which keeps the support
//! queries and the renderer exact and cheap.

/// Edge length of every cube (m). At the 64x64 `tabletop` camera a cube spans about 7 px.
pub const CUBE_EDGE: f64 = 0.06;
/// Half of [`CUBE_EDGE`].
pub const CUBE_HALF: f64 = CUBE_EDGE / 2.0;
/// Plate radius (m).
pub const PLATE_RADIUS: f64 = 0.08;
/// Plate height (m); its top is the support surface at z = PLATE_HEIGHT.
pub const PLATE_HEIGHT: f64 = 0.01;
/// Table top extent in x (m, robot base frame); outside it the renderer shows the background.
pub const TABLE_X: (f64, f64) = (-0.45, 1.1);
/// Table top extent in y (m).
pub const TABLE_Y: (f64, f64) = (-0.8, 0.8);

/// Colour of a cube; also its name in instructions ("the red cube").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CubeColour {
    /// (210, 40, 35).
    Red,
    /// (40, 170, 60).
    Green,
    /// (40, 80, 215).
    Blue,
}

impl CubeColour {
    /// Albedo in sRGB 0..255 before shading.
    pub fn rgb(self) -> [f32; 3] {
        match self {
            CubeColour::Red => [210.0, 40.0, 35.0],
            CubeColour::Green => [40.0, 170.0, 60.0],
            CubeColour::Blue => [40.0, 80.0, 215.0],
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            CubeColour::Red => "red",
            CubeColour::Green => "green",
            CubeColour::Blue => "blue",
        }
    }
}

/// One cube. `held_by` is the index of the effector carrying it (see [`crate::state`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Cube {
    /// Colour (and name).
    pub colour: CubeColour,
    /// Centre of the cube (m, robot base frame).
    pub centre: [f64; 3],
    /// Effector carrying the cube, if any.
    pub held_by: Option<usize>,
}

impl Cube {
    /// A free cube resting on the table at (x, y).
    pub fn on_table(colour: CubeColour, x: f64, y: f64) -> Self {
        Self {
            colour,
            centre: [x, y, CUBE_HALF],
            held_by: None,
        }
    }

    /// Height of the cube's bottom face.
    pub fn bottom(&self) -> f64 {
        self.centre[2] - CUBE_HALF
    }

    /// Height of the cube's top face.
    pub fn top(&self) -> f64 {
        self.centre[2] + CUBE_HALF
    }

    /// Whether (x, y) lies inside the cube's footprint.
    pub fn covers(&self, x: f64, y: f64) -> bool {
        (x - self.centre[0]).abs() <= CUBE_HALF && (y - self.centre[1]).abs() <= CUBE_HALF
    }
}

/// The plate: a flat white disc lying on the table.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Plate {
    /// Centre of the disc on the table (m).
    pub centre: [f64; 2],
}

impl Plate {
    /// Whether (x, y) lies on the plate (centre distance <= radius).
    pub fn covers(&self, x: f64, y: f64) -> bool {
        (x - self.centre[0]).hypot(y - self.centre[1]) <= PLATE_RADIUS
    }
}

/// What an object rests on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Support {
    /// The table top.
    Table,
    /// The plate.
    Plate,
    /// The top face of cube `i`.
    Cube(usize),
}

/// Objects on the table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scene {
    /// The cubes.
    pub cubes: Vec<Cube>,
    /// The plate, for tasks that use one.
    pub plate: Option<Plate>,
}

/// Slack (m) under which a surface still counts as "below" a cube's bottom face.
pub const SUPPORT_SLACK: f64 = 1e-3;

impl Scene {
    /// Index of the cube with `colour`.
    pub fn cube_index(&self, colour: CubeColour) -> Option<usize> {
        self.cubes.iter().position(|c| c.colour == colour)
    }

    /// The highest support surface under (x, y) whose top is at or below `below` (+ slack),
    /// ignoring cube `exclude`: the table, the plate when (x, y) is on it, or a cube top whose
    /// footprint holds (x, y). Returns the support and the height of its top.
    pub fn support_under(&self, x: f64, y: f64, below: f64, exclude: usize) -> (Support, f64) {
        let mut best = (Support::Table, 0.0);
        if let Some(plate) = &self.plate
            && plate.covers(x, y)
            && PLATE_HEIGHT <= below + SUPPORT_SLACK
        {
            best = (Support::Plate, PLATE_HEIGHT);
        }
        for (i, cube) in self.cubes.iter().enumerate() {
            if i != exclude && cube.covers(x, y) {
                let top = cube.top();
                if top <= below + SUPPORT_SLACK && top > best.1 {
                    best = (Support::Cube(i), top);
                }
            }
        }
        best
    }

    /// What cube `i` rests on: the support right under its bottom face (within 2 mm), or None
    /// when it is in the air (held, or mid-fall).
    pub fn resting_on(&self, i: usize) -> Option<Support> {
        let cube = self.cubes.get(i)?;
        if cube.held_by.is_some() {
            return None;
        }
        let (support, top) = self.support_under(cube.centre[0], cube.centre[1], cube.bottom(), i);
        ((cube.bottom() - top).abs() <= 2e-3).then_some(support)
    }

    /// Lets every free cube fall straight down onto the highest support under its centre,
    /// lowest cubes first so that a stack settles in one pass (a cube whose support was picked
    /// up drops onto whatever is below).
    pub fn settle(&mut self) {
        let mut order: Vec<usize> = (0..self.cubes.len())
            .filter(|&i| self.cubes[i].held_by.is_none())
            .collect();
        order.sort_by(|&a, &b| self.cubes[a].centre[2].total_cmp(&self.cubes[b].centre[2]));
        for i in order {
            let [x, y, _] = self.cubes[i].centre;
            let (_, top) = self.support_under(x, y, self.cubes[i].bottom(), i);
            self.cubes[i].centre[2] = top + CUBE_HALF;
        }
    }
}
