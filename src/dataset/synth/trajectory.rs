//! Smooth hand-held-like camera trajectories for the synthetic scenes, as closed-form functions
//! of time (so that poses at frame stamps and at motion-blur sub-frame times are exact).
//!
//! `loop-room`: an ellipse around the room centre (20 s period, looking outwards at the walls
//! with yaw, pitch, roll and height wobbles): frame 600 at 30 Hz is back at the start pose.
//! `desk`: an arc in front of the table (5 s period, out, across and back), looking at the table.
//! Wobble phases come from the seed; amplitudes keep speed ≤ 0.5 m/s and rotation ≤ 30 °/s.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use super::rng::SplitMix64;
use super::SceneKind;
use crate::geometry::{SE3, SO3};

/// A camera path: camera-to-world poses as a function of time (seconds from the first frame).
#[derive(Clone, Debug)]
pub struct Trajectory {
    kind: SceneKind,
    phases: [f64; 6],
}

impl Trajectory {
    /// The path of `kind` with wobble phases drawn from `seed`.
    pub fn new(kind: SceneKind, seed: u64) -> Self {
        let mut rng = SplitMix64::stream(seed, 0x7472_616a);
        let phases = std::array::from_fn(|_| rng.range(0.0, std::f64::consts::TAU));
        Self { kind, phases }
    }

    /// The period in seconds after which the pose repeats exactly.
    pub fn period(&self) -> f64 {
        match self.kind {
            SceneKind::LoopRoom => 20.0,
            SceneKind::Desk => 5.0,
        }
    }

    /// The camera-to-world pose at time `t` (camera `z` forward, `x` right, `y` down).
    pub fn pose(&self, t: f64) -> SE3 {
        let phase = std::f64::consts::TAU * t / self.period();
        let p = &self.phases;
        let (position, forward, roll) = match self.kind {
            SceneKind::LoopRoom => {
                let position = Vector3::new(
                    1.1 * phase.cos() + 0.05 * (2.0 * phase + p[0]).sin(),
                    0.8 * phase.sin() + 0.05 * (3.0 * phase + p[1]).sin(),
                    1.4 + 0.08 * (2.0 * phase + p[2]).sin(),
                );
                let yaw = phase + 0.12 * (3.0 * phase + p[3]).sin();
                let pitch = -0.1 + 0.1 * (2.0 * phase + p[4]).sin();
                let roll = 0.05 * (3.0 * phase + p[5]).sin();
                (position, direction(yaw, pitch), roll)
            }
            SceneKind::Desk => {
                let angle = -std::f64::consts::FRAC_PI_2 + 0.3 * phase.sin();
                let radius = 1.0 + 0.05 * (2.0 * phase + p[0]).sin();
                let position = Vector3::new(
                    radius * angle.cos(),
                    radius * angle.sin(),
                    1.2 + 0.05 * (phase + p[1]).sin(),
                );
                let target = Vector3::new(
                    0.08 * (2.0 * phase + p[2]).sin(),
                    0.06 * (phase + p[3]).sin(),
                    0.8,
                );
                let roll = 0.04 * (2.0 * phase + p[4]).sin();
                (position, (target - position).normalize(), roll)
            }
        };
        SE3::new(look_rotation(&forward, roll), position)
    }
}

/// The unit vector with the given yaw (about world `z`, from `x`) and pitch (up positive).
fn direction(yaw: f64, pitch: f64) -> Vector3<f64> {
    Vector3::new(
        pitch.cos() * yaw.cos(),
        pitch.cos() * yaw.sin(),
        pitch.sin(),
    )
}

/// The camera-to-world rotation looking along `forward` with world `z` up, rolled by `roll`
/// about the optical axis.
fn look_rotation(forward: &Vector3<f64>, roll: f64) -> SO3 {
    let z = forward.normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let level = Matrix3::from_columns(&[x, y, z]);
    let rolled = level * Rotation3::from_axis_angle(&Vector3::z_axis(), roll).into_inner();
    SO3::from_quaternion(UnitQuaternion::from_matrix(&rolled))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_periodic_and_hand_held_slow() {
        for kind in [SceneKind::LoopRoom, SceneKind::Desk] {
            let trajectory = Trajectory::new(kind, 11);
            let start = trajectory.pose(0.0);
            let end = trajectory.pose(trajectory.period());
            assert!((start.translation() - end.translation()).norm() < 1e-9);
            assert!((start.rotation().inverse() * end.rotation()).angle() < 1e-9);
            let dt = 1.0 / 300.0;
            let steps = (trajectory.period() / dt).round() as usize;
            let mut max_speed: f64 = 0.0;
            let mut max_rate: f64 = 0.0;
            for i in 0..steps {
                let a = trajectory.pose(i as f64 * dt);
                let b = trajectory.pose((i + 1) as f64 * dt);
                max_speed = max_speed.max((b.translation() - a.translation()).norm() / dt);
                max_rate = max_rate.max((a.rotation().inverse() * b.rotation()).angle() / dt);
            }
            assert!(max_speed <= 0.5, "{kind:?}: {max_speed} m/s");
            assert!(
                max_rate.to_degrees() <= 30.0,
                "{kind:?}: {} deg/s",
                max_rate.to_degrees()
            );
            assert!(max_speed > 0.1, "{kind:?} moves: {max_speed} m/s");
        }
    }

    #[test]
    fn the_camera_looks_along_its_z_axis_with_y_down() {
        let r = look_rotation(&Vector3::new(1.0, 0.0, 0.0), 0.0);
        let m = r.matrix();
        assert!((m.column(2) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((m.column(0) - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((m.column(1) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }
}
