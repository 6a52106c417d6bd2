//! The synthetic sequence generator behind `slamopt dataset synth`: renders a procedurally
//! textured room ([`SceneKind::LoopRoom`], one loop of ≈ 600 frames) or desk
//! ([`SceneKind::Desk`], ≈ 150 frames) along a smooth hand-held-like path, and writes it in TUM
//! RGB-D layout (RGB, 16-bit depth, ground truth, settings) and as a rectified stereo pair in an
//! EuRoC-like layout. Every byte written is a function of [`SynthOptions`] (seed included).
//!
//! Camera: 640×480 pinhole, `fx = fy = 525`, `cx = 319.5`, `cy = 239.5`, no distortion; stereo
//! `bf = 40` (baseline 40/525 ≈ 0.0762 m, the right camera on the left camera's `+x`).
//! Stamps start at 1 000 000 000 s and step by exactly 1/30 s (ns rounded to the nearest ns).
//!
//! Layout of `OUT_DIR`: `rgb/<s>.png` (RGB8), `depth/<s>.png` (16-bit, z-depth × 5000, 0 = none),
//! `rgb.txt`, `depth.txt` (TUM's three comment lines), `groundtruth.txt` (TUM, camera-to-world
//! at the frame stamps, 9 decimals), `settings.yaml` (ORB-SLAM2 keys), `synth.json` (the
//! options), and unless `stereo` is off `mav0/cam0|cam1/data/<ns>.png` (grey8) with `data.csv`
//! and `sensor.yaml` (body = cam0), `mav0/state_groundtruth_estimate0/data.csv` (cam0 poses).
//! Shading is Lambertian from one point light (no shadows, no specularities), so a surface
//! point has the same colour in every view; depth is rendered at the stamp, without noise/blur.

mod render;
mod rng;
mod scene;
mod texture;
mod trajectory;
mod writer;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

pub use render::ImageSize;
pub use scene::{Aabb, Scene};
pub use trajectory::Trajectory;

use crate::geometry::{PinholeCamera, StereoCamera};
use crate::geometry::{SE3, SO3};
use rng::SplitMix64;

/// Frame rate of every synthetic sequence (Hz).
pub const FRAME_RATE: f64 = 30.0;
/// The file `dataset synth` writes last into a rendered dataset (its options and provenance);
/// its presence marks a folder as rendered by slamopt.
pub const SYNTH_MARKER_FILE: &str = "synth.json";

/// Whether `dir` holds a sequence rendered by `slamopt dataset synth` (see
/// [`SYNTH_MARKER_FILE`]).
pub fn is_rendered_dataset(dir: &std::path::Path) -> bool {
    dir.join(SYNTH_MARKER_FILE).is_file()
}
/// The first frame's stamp in nanoseconds (1 000 000 000 s).
pub const FIRST_STAMP_NS: u64 = 1_000_000_000_000_000_000;
/// Depth PNG units per metre (TUM's factor).
pub const DEPTH_FACTOR: f64 = 5000.0;
/// Image size of every synthetic camera.
pub const IMAGE_SIZE: ImageSize = ImageSize {
    width: 640,
    height: 480,
};
/// Stereo `bf` (baseline × fx) in pixel·metres, also `Camera.bf` of the settings file.
pub const STEREO_BF: f64 = 40.0;
/// Exposure time in seconds over which `--blur` sub-frames are spread (centred on the stamp).
pub const EXPOSURE: f64 = 0.5 / FRAME_RATE;

/// The synthetic camera: TUM3-like intrinsics without distortion.
pub fn camera() -> PinholeCamera {
    PinholeCamera::new(525.0, 525.0, 319.5, 239.5)
}

/// The rectified stereo pair (left = the RGB-D camera).
pub fn stereo_camera() -> StereoCamera {
    StereoCamera::new(camera(), STEREO_BF)
}

/// The stamp of frame `index` in nanoseconds.
pub fn stamp_ns(index: usize) -> u64 {
    let offset = (index as u128 * 1_000_000_000 * 2 + 30) / 60; // index / 30 s, rounded
    FIRST_STAMP_NS + offset as u64
}

/// The stamp of frame `index` in seconds with 6 decimals, as written in the TUM files.
pub fn stamp_text(index: usize) -> String {
    let micros = (stamp_ns(index) + 500) / 1000;
    format!("{}.{:06}", micros / 1_000_000, micros % 1_000_000)
}

/// The scenes the generator can render.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SceneKind {
    /// A 6 × 5 × 3 m room with textured walls and furniture, one outward-looking loop.
    LoopRoom,
    /// A 4 × 4.2 × 2.6 m room with a cluttered table, a short sweep in front of it.
    Desk,
}

impl SceneKind {
    /// The command-line name (`loop-room`, `desk`).
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::LoopRoom => "loop-room",
            SceneKind::Desk => "desk",
        }
    }

    /// Frames of the default sequence: one period of the trajectory at 30 Hz.
    pub fn default_frames(self) -> usize {
        match self {
            SceneKind::LoopRoom => 600,
            SceneKind::Desk => 150,
        }
    }
}

impl FromStr for SceneKind {
    type Err = SynthError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "loop-room" => Ok(SceneKind::LoopRoom),
            "desk" => Ok(SceneKind::Desk),
            other => Err(SynthError::InvalidOption {
                field: "scene",
                reason: format!("unknown scene '{other}' (expected loop-room or desk)"),
            }),
        }
    }
}

/// What to generate.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    /// The scene.
    pub scene: SceneKind,
    /// Number of frames; `None` = the scene's [`SceneKind::default_frames`].
    pub frames: Option<usize>,
    /// Seed of the textures, the trajectory wobble and the image noise.
    pub seed: u64,
    /// Standard deviation of additive Gaussian image noise in 8-bit grey levels (0 = none).
    pub noise_sigma: f64,
    /// Motion-blur sub-frames averaged per image (1 = no blur).
    pub blur_subframes: usize,
    /// Whether to write the stereo pair (`mav0/`).
    pub stereo: bool,
    /// Worker threads (`None` = the available parallelism); the output does not depend on it.
    pub threads: Option<usize>,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            scene: SceneKind::LoopRoom,
            frames: None,
            seed: 0,
            noise_sigma: 0.0,
            blur_subframes: 1,
            stereo: true,
            threads: None,
        }
    }
}

impl SynthOptions {
    /// The number of frames to render.
    pub fn frame_count(&self) -> usize {
        self.frames.unwrap_or(self.scene.default_frames())
    }

    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), SynthError> {
        let invalid = |field, reason: &str| {
            Err(SynthError::InvalidOption {
                field,
                reason: reason.to_string(),
            })
        };
        let frames = self.frame_count();
        if frames == 0 || frames > 100_000 {
            return invalid("frames", "must be in 1..=100000");
        }
        if !self.noise_sigma.is_finite() || !(0.0..=100.0).contains(&self.noise_sigma) {
            return invalid("noise", "must be a finite sigma in [0, 100] grey levels");
        }
        if !(1..=32).contains(&self.blur_subframes) {
            return invalid("blur", "must be 1..=32 sub-frames (1 = no blur)");
        }
        if self.threads == Some(0) {
            return invalid("threads", "must be at least 1");
        }
        Ok(())
    }
}

/// What was generated.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthSummary {
    /// The output folder.
    pub out_dir: PathBuf,
    /// The scene.
    pub scene: SceneKind,
    /// Frames written.
    pub frames: usize,
    /// First and last stamps in nanoseconds.
    pub stamps_ns: (u64, u64),
    /// Length of the camera path over the frames, metres.
    pub path_length: f64,
    /// Whether the stereo pair was written.
    pub stereo: bool,
    /// Number of files written.
    pub files_written: usize,
}

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// An option is out of range.
    #[error("invalid synth option {field}: {reason}")]
    InvalidOption {
        /// The option name (as on the command line).
        field: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// The output folder cannot be used.
    #[error("output folder {path}: {reason}")]
    BadOutputDir {
        /// The folder.
        path: PathBuf,
        /// Why (exists as a file, not empty).
        reason: &'static str,
    },
    /// Writing a file or creating a folder failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("cannot encode {path}: {source}")]
    Encode {
        /// The image file.
        path: PathBuf,
        /// The encoder's error.
        source: image::ImageError,
    },
}

impl SynthError {
    /// True for errors caused by the caller's options or paths (exit status 2), including an
    /// output folder that cannot be created where it was asked for (no permission, a file in
    /// the way); not a write that fails midway (a full disk).
    pub fn is_bad_input(&self) -> bool {
        match self {
            SynthError::InvalidOption { .. } | SynthError::BadOutputDir { .. } => true,
            SynthError::Io { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::PermissionDenied
                    | std::io::ErrorKind::NotADirectory
                    | std::io::ErrorKind::ReadOnlyFilesystem
            ),
            SynthError::Encode { .. } => false,
        }
    }
}

/// Generates the sequence into `out_dir` (created; must be absent or empty).
pub fn generate(options: &SynthOptions, out_dir: &Path) -> Result<SynthSummary, SynthError> {
    generate_with_progress(options, out_dir, &|_, _| {})
}

/// [`generate`], calling `progress(frames_done, frames_total)` after each frame (from worker
/// threads, in completion order).
pub fn generate_with_progress(
    options: &SynthOptions,
    out_dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SynthSummary, SynthError> {
    options.validate()?;
    writer::prepare_output(out_dir, options.stereo)?;
    let frames = options.frame_count();
    let scene = Scene::build(options.scene, options.seed);
    let trajectory = Trajectory::new(options.scene, options.seed);
    let poses: Vec<SE3> = (0..frames)
        .map(|i| trajectory.pose(i as f64 / FRAME_RATE))
        .collect();
    let context = FrameContext {
        scene: &scene,
        trajectory: &trajectory,
        options,
        out_dir,
    };
    let threads = options
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, frames);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let first_error: Mutex<Option<SynthError>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| loop {
                let index = next.fetch_add(1, Ordering::Relaxed);
                if index >= frames {
                    break;
                }
                if let Err(err) = context.write_frame(index) {
                    let mut slot = first_error.lock().unwrap_or_else(|e| e.into_inner());
                    slot.get_or_insert(err);
                    next.store(frames, Ordering::Relaxed);
                    break;
                }
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, frames);
            });
        }
    });
    if let Some(err) = first_error.into_inner().unwrap_or_else(|e| e.into_inner()) {
        return Err(err);
    }
    let text_files = writer::write_text_files(out_dir, options, &poses)?;
    let path_length = poses
        .windows(2)
        .map(|w| (w[1].translation() - w[0].translation()).norm())
        .sum();
    let images_per_frame = if options.stereo { 4 } else { 2 };
    Ok(SynthSummary {
        out_dir: out_dir.to_path_buf(),
        scene: options.scene,
        frames,
        stamps_ns: (stamp_ns(0), stamp_ns(frames - 1)),
        path_length,
        stereo: options.stereo,
        files_written: frames * images_per_frame + text_files,
    })
}

/// Shared read-only state of the frame workers.
struct FrameContext<'a> {
    scene: &'a Scene,
    trajectory: &'a Trajectory,
    options: &'a SynthOptions,
    out_dir: &'a Path,
}

/// Luma of linear RGB (ITU-R BT.601 weights, as OpenCV's RGB→grey).
fn luma(rgb: &[f32]) -> f32 {
    0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
}

/// 8-bit quantisation with optional seeded Gaussian noise in grey levels.
fn quantize(values: impl Iterator<Item = f32>, sigma: f64, rng: &mut SplitMix64) -> Vec<u8> {
    values
        .map(|v| {
            let noise = if sigma > 0.0 {
                sigma * rng.gaussian()
            } else {
                0.0
            };
            // Clamped to [0, 255.5): `+ 0.5` then truncation rounds half up.
            ((255.0 * f64::from(v) + noise).clamp(0.0, 255.0) + 0.5) as u8
        })
        .collect()
}

impl FrameContext<'_> {
    /// Renders frame `index` (with blur sub-frames) and writes its images.
    fn write_frame(&self, index: usize) -> Result<(), SynthError> {
        let size = IMAGE_SIZE;
        let pixels = size.width * size.height;
        let camera = camera();
        let baseline = stereo_camera().baseline();
        let right_offset = SE3::new(SO3::identity(), nalgebra::Vector3::new(baseline, 0.0, 0.0));
        let t = index as f64 / FRAME_RATE;
        let subframes = self.options.blur_subframes;
        let weight = 1.0 / subframes as f32;
        let mut left = vec![0.0f32; 3 * pixels];
        let mut right = if self.options.stereo {
            vec![0.0f32; 3 * pixels]
        } else {
            Vec::new()
        };
        let mut depth = vec![0.0f32; pixels];
        let mut depth_done = false;
        for k in 0..subframes {
            let offset = if subframes == 1 {
                0.0
            } else {
                ((k as f64 + 0.5) / subframes as f64 - 0.5) * EXPOSURE
            };
            let pose = self.trajectory.pose(t + offset);
            let at_stamp = offset.abs() < 1e-12;
            let depth_target = (at_stamp && !depth_done).then_some(depth.as_mut_slice());
            depth_done |= at_stamp;
            render::render_into(
                self.scene,
                &camera,
                size,
                &pose,
                weight,
                &mut left,
                depth_target,
            );
            if self.options.stereo {
                let right_pose = pose * right_offset;
                render::render_into(
                    self.scene,
                    &camera,
                    size,
                    &right_pose,
                    weight,
                    &mut right,
                    None,
                );
            }
        }
        if !depth_done {
            // Even sub-frame counts have no sub-frame at the stamp: depth from a separate pass.
            let mut scratch = vec![0.0f32; 3 * pixels];
            let pose = self.trajectory.pose(t);
            render::render_into(
                self.scene,
                &camera,
                size,
                &pose,
                0.0,
                &mut scratch,
                Some(&mut depth),
            );
        }
        let sigma = self.options.noise_sigma;
        let noise_rng = |channel: u64| {
            SplitMix64::stream(
                self.options.seed ^ 0x6e6f_6973_6500_0000,
                index as u64 * 4 + channel,
            )
        };
        let rgb8 = quantize(left.iter().copied(), sigma, &mut noise_rng(0));
        let depth16: Vec<u16> = depth
            .iter()
            .map(|&z| {
                let units = (f64::from(z) * DEPTH_FACTOR).round();
                if z > 0.0 && units <= f64::from(u16::MAX) {
                    units as u16
                } else {
                    0
                }
            })
            .collect();
        let stamp = stamp_text(index);
        writer::write_png_rgb(
            &self.out_dir.join("rgb").join(format!("{stamp}.png")),
            size,
            &rgb8,
        )?;
        writer::write_png_depth(
            &self.out_dir.join("depth").join(format!("{stamp}.png")),
            size,
            &depth16,
        )?;
        if self.options.stereo {
            let ns = stamp_ns(index);
            let grey_left = quantize(left.chunks_exact(3).map(luma), sigma, &mut noise_rng(1));
            let grey_right = quantize(right.chunks_exact(3).map(luma), sigma, &mut noise_rng(2));
            let mav0 = self.out_dir.join("mav0");
            writer::write_png_grey(
                &mav0.join("cam0/data").join(format!("{ns}.png")),
                size,
                &grey_left,
            )?;
            writer::write_png_grey(
                &mav0.join("cam1/data").join(format!("{ns}.png")),
                size,
                &grey_right,
            )?;
        }
        Ok(())
    }
}
