//! The Reacher arm of MuJoCo's `reacher.xml`, as MuJoCo simulates it.
//!
//! [`ReacherParams`] is the robot as data (any fault is a change of it); [`ReacherModel`] is
//! what the dynamics need, derived once from the parameters (masses and inertias from the
//! capsule geometry, the joint-limit constants); [`Plant`] integrates it with MuJoCo's RK4,
//! including the soft joint limit at every stage; [`BatchPlant`] steps `N` arms at once
//! (vectorised across arms, bit-identical to [`Plant`]). `../shared/reference/README.md` (copied to
//! `tests/data/reacher/README.md`) states the model and the tests check it against MuJoCo.

mod batch;
pub mod lanes;
mod model;
mod params;
mod plant;
pub mod reach;

pub use batch::BatchPlant;
pub use model::{ReacherModel, inertia_of_capsule};
pub use params::{ParamError, ReacherParams};
pub use plant::{ACT, OBS, Plant, PlantError, PlantState};
