//! Trajectory files as evo reads them: TUM (`t tx ty tz qx qy qz qw`), KITTI (12 numbers of
//! the 3x4 matrix per line, matched by index or stamped from a times file) and the EuRoC
//! ground-truth csv (`ns,x,y,z,qw,qx,qy,qz,...`), plus TUM and KITTI writers.
//!
//! Readers are strict: every malformed line (wrong column count, text that is not a
//! number, NaN or infinity, a zero quaternion) is an [`EvalError::Malformed`] naming the
//! file and the 1-based line. Lines starting with `#` and blank lines are skipped.

use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::EvalError;

/// A rigid pose (camera-to-world for TUM and KITTI files): rotation and translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation matrix (orthonormal up to the precision of the file).
    pub rotation: Matrix3<f64>,
    /// Translation (the position of the pose).
    pub translation: Vector3<f64>,
}

impl Pose {
    /// Builds a pose from a quaternion `(w, x, y, z)` and a position, with the formula of
    /// evo's `transformations.quaternion_matrix` (the quaternion is normalised).
    pub fn from_quaternion_wxyz(quaternion: [f64; 4], translation: Vector3<f64>) -> Pose {
        let norm_squared: f64 = quaternion.iter().map(|v| v * v).sum();
        let factor = (2.0 / norm_squared).sqrt();
        let q = quaternion.map(|v| v * factor);
        let outer = |i: usize, j: usize| q[i] * q[j];
        let rotation = Matrix3::new(
            1.0 - outer(2, 2) - outer(3, 3),
            outer(1, 2) - outer(3, 0),
            outer(1, 3) + outer(2, 0),
            outer(1, 2) + outer(3, 0),
            1.0 - outer(1, 1) - outer(3, 3),
            outer(2, 3) - outer(1, 0),
            outer(1, 3) - outer(2, 0),
            outer(2, 3) + outer(1, 0),
            1.0 - outer(1, 1) - outer(2, 2),
        );
        Pose {
            rotation,
            translation,
        }
    }

    /// The identity pose.
    pub fn identity() -> Pose {
        Pose {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// The pose as a homogeneous 4x4 matrix.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut matrix = Matrix4::identity();
        matrix
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.rotation);
        matrix
            .fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&self.translation);
        matrix
    }

    /// The inverse of a rigid pose: `(Rᵀ, −Rᵀt)` (as evo's `se3_inverse`).
    pub fn inverse(&self) -> Pose {
        let rotation = self.rotation.transpose();
        Pose {
            rotation,
            translation: -(rotation * self.translation),
        }
    }

    /// Composition `self · other`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// The relative pose `self⁻¹ · other` (evo's `relative_se3(self, other)`).
    pub fn relative_to(&self, other: &Pose) -> Pose {
        self.inverse().compose(other)
    }

    /// The unit quaternion `(w, x, y, z)` of the rotation, with `w ≥ 0`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        let q = super::metrics::rotation_quaternion_xyzw(&self.rotation);
        [q[3], q[0], q[1], q[2]]
    }
}

/// The trajectory file formats slamopt reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryFormat {
    /// TUM: `t tx ty tz qx qy qz qw` per line, `#` comments.
    Tum,
    /// KITTI: 12 numbers per line (row-major 3x4 `[R|t]`), no stamps.
    Kitti,
    /// EuRoC ground-truth csv: `ns,x,y,z,qw,qx,qy,qz,...` with a `#` header.
    EurocCsv,
}

/// A trajectory read from a file: poses, their stamps (seconds) when the format has them,
/// and the line each pose came from (for error messages).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// The file the trajectory was read from (used in messages).
    pub source: PathBuf,
    /// One pose per line of the file.
    pub poses: Vec<Pose>,
    /// Stamps in seconds, one per pose; `None` for KITTI without a times file.
    pub stamps: Option<Vec<f64>>,
    /// The 1-based line number of each pose in `source`.
    pub lines: Vec<usize>,
}

impl Trajectory {
    /// A trajectory built in memory (e.g. from a SLAM run); `source` names it in messages
    /// and pose `i` counts as line `i + 1`.
    pub fn new(source: impl Into<PathBuf>, poses: Vec<Pose>, stamps: Option<Vec<f64>>) -> Self {
        let lines = (1..=poses.len()).collect();
        Trajectory {
            source: source.into(),
            poses,
            stamps,
            lines,
        }
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True when the trajectory has no pose (readers never return such a trajectory).
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Checks the invariants the readers guarantee (for trajectories built by hand): at least
    /// one pose, one stamp and one line number per pose, finite values.
    pub fn validate(&self) -> Result<(), EvalError> {
        let invalid = |what: String| {
            Err(EvalError::InvalidOption(format!(
                "{}: {what}",
                self.source.display()
            )))
        };
        if self.poses.is_empty() {
            return invalid("the trajectory has no poses".into());
        }
        if let Some(stamps) = &self.stamps {
            if stamps.len() != self.poses.len() {
                return invalid(format!(
                    "{} stamps for {} poses",
                    stamps.len(),
                    self.poses.len()
                ));
            }
            if !stamps.iter().all(|stamp| stamp.is_finite()) {
                return invalid("non-finite stamp".into());
            }
        }
        if self.lines.len() != self.poses.len() {
            return invalid(format!(
                "{} line numbers for {} poses",
                self.lines.len(),
                self.poses.len()
            ));
        }
        let finite = |pose: &Pose| {
            pose.rotation.iter().all(|v| v.is_finite())
                && pose.translation.iter().all(|v| v.is_finite())
        };
        if let Some(index) = self.poses.iter().position(|pose| !finite(pose)) {
            return invalid(format!("pose {index} has non-finite values"));
        }
        Ok(())
    }

    /// Arc length of the positions (sum of distances between consecutive positions).
    pub fn path_length(&self) -> f64 {
        path_length(&self.poses)
    }

    /// The first pose whose stamp is earlier than the one before it, as
    /// `(index, stamp, previous stamp)`.
    pub fn first_decreasing_stamp(&self) -> Option<(usize, f64, f64)> {
        let stamps = self.stamps.as_ref()?;
        stamps
            .windows(2)
            .position(|pair| pair[1] < pair[0])
            .map(|i| (i + 1, stamps[i + 1], stamps[i]))
    }

    /// Replaces the stamps with those of a times file (one number per line, e.g. KITTI's
    /// `times.txt`); the counts must agree.
    pub fn set_stamps_from_times_file(&mut self, times_path: &Path) -> Result<(), EvalError> {
        let (stamps, _) = read_times_file(times_path)?;
        if stamps.len() != self.poses.len() {
            return Err(EvalError::InvalidOption(format!(
                "{} has {} stamps but {} has {} poses",
                times_path.display(),
                stamps.len(),
                self.source.display(),
                self.poses.len()
            )));
        }
        self.stamps = Some(stamps);
        Ok(())
    }
}

/// Arc length of a sequence of poses (evo's `geometry.arc_len` of the positions).
pub fn path_length(poses: &[Pose]) -> f64 {
    poses
        .windows(2)
        .map(|pair| (pair[1].translation - pair[0].translation).norm())
        .sum()
}

/// Reads a trajectory file in the given format.
pub fn read_trajectory(path: &Path, format: TrajectoryFormat) -> Result<Trajectory, EvalError> {
    let bytes = std::fs::read(path).map_err(|source| EvalError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_trajectory(path, &bytes, format)
}

/// Parses the contents of a trajectory file (`path` is only used in messages).
pub fn parse_trajectory(
    path: &Path,
    bytes: &[u8],
    format: TrajectoryFormat,
) -> Result<Trajectory, EvalError> {
    let text = text_of(path, bytes)?;
    let reader = LineParser::new(path);
    let capacity = text.len() / 64 + 1;
    let mut poses = Vec::with_capacity(capacity);
    let mut stamps = Vec::with_capacity(capacity);
    let mut lines = Vec::with_capacity(capacity);
    for (index, raw_line) in text.lines().enumerate() {
        let line_number = index + 1;
        let line = raw_line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        match format {
            TrajectoryFormat::Tum => {
                let v: [f64; 8] = reader.numbers(line, line_number, Separator::Whitespace, 8)?;
                let q = [v[7], v[4], v[5], v[6]];
                reader.check_quaternion(&q, line_number)?;
                stamps.push(v[0]);
                poses.push(Pose::from_quaternion_wxyz(
                    q,
                    Vector3::new(v[1], v[2], v[3]),
                ));
            }
            TrajectoryFormat::EurocCsv => {
                let v: [f64; 8] = reader.numbers(line, line_number, Separator::Comma, 8)?;
                let q = [v[4], v[5], v[6], v[7]];
                reader.check_quaternion(&q, line_number)?;
                stamps.push(v[0] / 1e9);
                poses.push(Pose::from_quaternion_wxyz(
                    q,
                    Vector3::new(v[1], v[2], v[3]),
                ));
            }
            TrajectoryFormat::Kitti => {
                let v: [f64; 12] = reader.numbers(line, line_number, Separator::Whitespace, 12)?;
                let rotation = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
                reader.check_rotation(&rotation, line_number)?;
                poses.push(Pose {
                    rotation,
                    translation: Vector3::new(v[3], v[7], v[11]),
                });
            }
        }
        lines.push(line_number);
    }
    if poses.is_empty() {
        return Err(EvalError::Empty {
            path: path.to_path_buf(),
            what: "no poses (the file is empty or holds only comments and blank lines)".into(),
        });
    }
    Ok(Trajectory {
        source: path.to_path_buf(),
        poses,
        stamps: (format != TrajectoryFormat::Kitti).then_some(stamps),
        lines,
    })
}

/// Reads a times file (one stamp in seconds per line, `#` comments); returns the stamps and
/// their line numbers.
pub fn read_times_file(path: &Path) -> Result<(Vec<f64>, Vec<usize>), EvalError> {
    let bytes = std::fs::read(path).map_err(|source| EvalError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let text = text_of(path, &bytes)?;
    let reader = LineParser::new(path);
    let mut stamps = Vec::new();
    let mut lines = Vec::new();
    for (index, raw_line) in text.lines().enumerate() {
        let line = raw_line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let [stamp]: [f64; 1] = reader.numbers(line, index + 1, Separator::Whitespace, 1)?;
        stamps.push(stamp);
        lines.push(index + 1);
    }
    if stamps.is_empty() {
        return Err(EvalError::Empty {
            path: path.to_path_buf(),
            what: "no stamps (the times file is empty)".into(),
        });
    }
    Ok((stamps, lines))
}

fn text_of<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a str, EvalError> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    std::str::from_utf8(bytes).map_err(|err| {
        let line = bytes[..err.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1;
        EvalError::Malformed {
            path: path.to_path_buf(),
            line,
            message: "not UTF-8 text (is this a binary file?)".into(),
        }
    })
}

#[derive(Debug, Clone, Copy)]
enum Separator {
    Whitespace,
    Comma,
}

struct LineParser<'p> {
    path: &'p Path,
}

impl<'p> LineParser<'p> {
    fn new(path: &'p Path) -> Self {
        LineParser { path }
    }

    fn malformed(&self, line: usize, message: String) -> EvalError {
        EvalError::Malformed {
            path: self.path.to_path_buf(),
            line,
            message,
        }
    }

    /// Parses the first `N` fields of a line. Whitespace-separated formats need exactly `N`
    /// fields; the comma-separated EuRoC csv needs at least `N` (extra columns are ignored,
    /// as evo reads only the first eight).
    fn numbers<const N: usize>(
        &self,
        line: &str,
        line_number: usize,
        separator: Separator,
        expected: usize,
    ) -> Result<[f64; N], EvalError> {
        let mut values = [0.0; N];
        let mut count = 0usize;
        match separator {
            Separator::Whitespace => {
                for field in line.split_ascii_whitespace() {
                    if count < N {
                        values[count] = self.number(field, count, line_number)?;
                    }
                    count += 1;
                }
                if count != expected {
                    return Err(self.malformed(
                        line_number,
                        format!("expected {expected} numbers separated by spaces, found {count}"),
                    ));
                }
            }
            Separator::Comma => {
                let line = line.strip_suffix(',').unwrap_or(line);
                for field in line.split(',').take(N) {
                    values[count] = self.number(field, count, line_number)?;
                    count += 1;
                }
                if count < expected {
                    return Err(self.malformed(
                        line_number,
                        format!(
                            "expected at least {expected} comma-separated numbers \
                             (ns,x,y,z,qw,qx,qy,qz), found {count}"
                        ),
                    ));
                }
            }
        }
        Ok(values)
    }

    fn number(&self, field: &str, column: usize, line_number: usize) -> Result<f64, EvalError> {
        let field = field.trim();
        let value: f64 = field.parse().map_err(|_| {
            self.malformed(
                line_number,
                format!(
                    "column {}: '{}' is not a number",
                    column + 1,
                    shorten(field)
                ),
            )
        })?;
        if !value.is_finite() {
            return Err(self.malformed(
                line_number,
                format!(
                    "column {}: non-finite value '{}'",
                    column + 1,
                    shorten(field)
                ),
            ));
        }
        Ok(value)
    }

    /// Refuses a 3x3 block that is not (close to) a rotation: KITTI files print 6-9
    /// significant digits, so 1e-2 leaves ample room while catching shuffled columns,
    /// zeros and scaled matrices.
    fn check_rotation(&self, rotation: &Matrix3<f64>, line_number: usize) -> Result<(), EvalError> {
        let gram_error = (rotation.transpose() * rotation - Matrix3::identity())
            .abs()
            .max();
        let determinant = rotation.determinant();
        if gram_error > 1e-2 || (determinant - 1.0).abs() > 1e-2 {
            return Err(self.malformed(
                line_number,
                format!(
                    "the 3x3 part is not a rotation matrix (det {determinant:.6}, \
                     max |RᵀR - I| {gram_error:.2e})"
                ),
            ));
        }
        Ok(())
    }

    fn check_quaternion(&self, q: &[f64; 4], line_number: usize) -> Result<(), EvalError> {
        let norm_squared: f64 = q.iter().map(|v| v * v).sum();
        if norm_squared < 4.0 * f64::EPSILON || !norm_squared.is_finite() {
            return Err(self.malformed(
                line_number,
                "the quaternion has (almost) zero norm; it is not a rotation".into(),
            ));
        }
        Ok(())
    }
}

fn shorten(field: &str) -> String {
    const MAX: usize = 40;
    if field.chars().count() <= MAX {
        field.to_string()
    } else {
        let prefix: String = field.chars().take(MAX).collect();
        format!("{prefix}...")
    }
}

/// Writes poses with stamps in TUM format (`t tx ty tz qx qy qz qw`).
pub fn write_tum(path: &Path, stamps: &[f64], poses: &[Pose]) -> Result<(), EvalError> {
    write_with(path, |out| {
        for (stamp, pose) in stamps.iter().zip(poses) {
            let t = pose.translation;
            let [w, x, y, z] = pose.quaternion_wxyz();
            writeln!(out, "{stamp} {} {} {} {x} {y} {z} {w}", t.x, t.y, t.z)?;
        }
        Ok(())
    })
}

/// Writes poses in KITTI format (the 3x4 `[R|t]` row-major, 12 numbers a line).
pub fn write_kitti(path: &Path, poses: &[Pose]) -> Result<(), EvalError> {
    write_with(path, |out| {
        for pose in poses {
            let r = pose.rotation;
            let t = pose.translation;
            writeln!(
                out,
                "{} {} {} {} {} {} {} {} {} {} {} {}",
                r[(0, 0)],
                r[(0, 1)],
                r[(0, 2)],
                t.x,
                r[(1, 0)],
                r[(1, 1)],
                r[(1, 2)],
                t.y,
                r[(2, 0)],
                r[(2, 1)],
                r[(2, 2)],
                t.z
            )?;
        }
        Ok(())
    })
}

pub(crate) fn write_with(
    path: &Path,
    body: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), EvalError> {
    let to_error = |source| EvalError::Write {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::create(path).map_err(to_error)?;
    let mut out = std::io::BufWriter::new(file);
    body(&mut out).map_err(to_error)?;
    out.flush().map_err(to_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, format: TrajectoryFormat) -> Result<Trajectory, EvalError> {
        parse_trajectory(Path::new("test.txt"), text.as_bytes(), format)
    }

    #[test]
    fn tum_reads_poses_and_skips_comments() {
        let traj = parse(
            "# comment\n1.0 1 2 3 0 0 0 1\n\n2.5 4 5 6 0 0 0.7071067811865476 0.7071067811865476\n",
            TrajectoryFormat::Tum,
        )
        .expect("valid file");
        assert_eq!(traj.len(), 2);
        assert_eq!(traj.lines, vec![2, 4]);
        assert_eq!(traj.stamps, Some(vec![1.0, 2.5]));
        assert_eq!(traj.poses[0].translation, Vector3::new(1.0, 2.0, 3.0));
        let r = traj.poses[1].rotation;
        assert!((r[(0, 1)] + 1.0).abs() < 1e-12 && (r[(1, 0)] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn malformed_lines_name_the_line() {
        let err = parse("1 2 3 4 5 6 7 1\n1 2 3\n", TrajectoryFormat::Tum).expect_err("bad");
        assert!(
            err.to_string().starts_with("test.txt:2: expected 8"),
            "{err}"
        );
        let err = parse("1 2 3 4 nan 6 7 1\n", TrajectoryFormat::Tum).expect_err("bad");
        assert!(
            err.to_string().contains("test.txt:1: column 5: non-finite"),
            "{err}"
        );
        let err = parse("1 2 x 4 5 6 7 1\n", TrajectoryFormat::Tum).expect_err("bad");
        assert!(err.to_string().contains("'x' is not a number"), "{err}");
        let err = parse("1 2 3 4 0 0 0 0\n", TrajectoryFormat::Tum).expect_err("bad");
        assert!(err.to_string().contains("zero norm"), "{err}");
        let err = parse("1 0 0 0 0 1 0 0 0 0 2 0\n", TrajectoryFormat::Kitti).expect_err("bad");
        assert!(
            err.to_string()
                .contains("test.txt:1: the 3x3 part is not a rotation"),
            "{err}"
        );
        let err = parse("0 1 0 0 1 0 0 0 0 0 1 0\n", TrajectoryFormat::Kitti).expect_err("bad");
        assert!(
            err.to_string().contains("not a rotation"),
            "reflection: {err}"
        );
        let err = parse("# only\n\n", TrajectoryFormat::Tum).expect_err("empty");
        assert!(matches!(err, EvalError::Empty { .. }));
    }

    #[test]
    fn euroc_converts_nanoseconds_and_ignores_extra_columns() {
        let traj = parse(
            "#timestamp,x,y,z,qw,qx,qy,qz,vx\n1403715524907143168,1,2,3,1,0,0,0,9\n",
            TrajectoryFormat::EurocCsv,
        )
        .expect("valid");
        let stamps = traj.stamps.expect("stamps");
        assert_eq!(stamps[0], 1403715524907143168.0 / 1e9);
        assert_eq!(traj.poses[0].rotation, Matrix3::identity());
    }

    #[test]
    fn kitti_round_trips_through_the_writer() {
        let text = "1 0 0 1.5 0 1 0 2.5 0 0 1 3.5\n0 -1 0 1 1 0 0 2 0 0 1 3\n";
        let traj = parse(text, TrajectoryFormat::Kitti).expect("valid");
        assert!(traj.stamps.is_none());
        let dir = std::env::temp_dir().join(format!("slamopt_kitti_{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let out = dir.join("k.txt");
        write_kitti(&out, &traj.poses).expect("write");
        let again = read_trajectory(&out, TrajectoryFormat::Kitti).expect("read back");
        assert_eq!(again.poses, traj.poses);
        let tum = dir.join("t.txt");
        write_tum(&tum, &[0.5, 1.5], &traj.poses).expect("write tum");
        let tum_again = read_trajectory(&tum, TrajectoryFormat::Tum).expect("read tum");
        for (a, b) in tum_again.poses.iter().zip(&traj.poses) {
            assert!((a.rotation - b.rotation).norm() < 1e-12);
            assert_eq!(a.translation, b.translation);
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
