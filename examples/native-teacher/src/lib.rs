//! `native-teacher`: a teacher and an environment in one native library, loaded at run time
//! with `moc --plugin target/debug/libnative_teacher.so`.
//!
//! - `native-band` (teacher): tasks of intermediate difficulty. It keeps the last `buffer`
//!   tasks with their competence (fractional success); a proposal replays a remembered task
//!   whose competence lies in `[low, high]`, perturbed by Gaussian noise of `noise` times the box
//!   width, or, with probability `explore` (and while none is in the band), a uniform task.
//!   This is GoalGAN's "goals of intermediate difficulty" with replay instead of a generator.
//! - `native-point` (env): a damped 2-D point mass pushed by its action towards a goal, with a
//!   settable start and goal.

mod band;
mod point;

pub use band::{BandConfig, BandTeacher};
pub use point::{PointConfig, PointEnv};

moc_api::export_plugin!(teachers: [BandTeacher], envs: [PointEnv]);
