//! The frame iterator: decodes the images of a sequence with the `image` crate on a
//! background thread, a bounded number of frames ahead of the consumer, and yields
//! `Result<Frame, DatasetError>` (an error names the file; iteration stops after it).
//!
//! Grey conversion of colour images uses OpenCV's `cvtColor` 8-bit fixed-point weights
//! (Y = (4899 R + 9617 G + 1868 B + 8192) >> 14, i.e. 0.299 / 0.587 / 0.114), applied to the
//! true channel order of the PNG. (ORB-SLAM2 reads TUM images as BGR with `cv::imread` and,
//! because `Camera.RGB: 1`, converts them with RGB2GRAY, i.e. with the red and blue weights
//! swapped; slamopt does not reproduce that quirk.) 16-bit depth becomes metres by dividing
//! by the depth factor; 0 (no measurement) stays 0.
//!
//! A reader built with a [`StereoRectifier`] ([`FrameReader::with_rectifier`], what
//! [`super::Sequence::frame_reader`] does for EuRoC stereo) rectifies the left and right grey
//! images on the decoding thread, as ORB-SLAM2's `stereo_euroc` does with `cv::remap`.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;

use super::error::DatasetError;
use super::rectify::{RectificationMap, StereoRectifier};
use super::sequence::FrameEntry;

/// An 8-bit grey image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GreyImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` intensities.
    pub pixels: Vec<u8>,
}

/// An 8-bit RGB image, row-major, interleaved `r g b`.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `3 * width * height` bytes.
    pub pixels: Vec<u8>,
}

/// A depth map in metres (0 = no measurement), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` depths in metres.
    pub metres: Vec<f32>,
}

/// What to decode for each frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOptions {
    /// Decode the colour image as RGB (TUM); grey images are expanded.
    pub rgb: bool,
    /// Decode the right image of stereo pairs (grey).
    pub right: bool,
    /// Decode the associated depth image.
    pub depth: bool,
    /// Raw depth units per metre (5000 for TUM).
    pub depth_factor: f64,
    /// Frames decoded ahead of the consumer (channel bound, at least 1).
    pub prefetch: usize,
}

impl Default for FrameOptions {
    fn default() -> Self {
        FrameOptions {
            rgb: false,
            right: false,
            depth: false,
            depth_factor: 5000.0,
            prefetch: 4,
        }
    }
}

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The frame's index in the sequence.
    pub index: usize,
    /// Stamp in seconds.
    pub stamp: f64,
    /// The (left) image in 8-bit grey.
    pub grey: GreyImage,
    /// The colour image, when requested.
    pub rgb: Option<RgbImage>,
    /// The right grey image, when requested and the frame has one.
    pub right: Option<GreyImage>,
    /// The depth map, when requested and the frame has one.
    pub depth: Option<DepthImage>,
}

/// Converts one RGB pixel to grey exactly as OpenCV's 8-bit `cvtColor` does.
pub fn grey_from_rgb(r: u8, g: u8, b: u8) -> u8 {
    const SHIFT: u32 = 14;
    let y = 4899 * u32::from(r) + 9617 * u32::from(g) + 1868 * u32::from(b) + (1 << (SHIFT - 1));
    // At most (4899 + 9617 + 1868) * 255 + 8192 < 2^22, so y >> 14 <= 255.
    (y >> SHIFT) as u8
}

fn decode_error(path: &Path, message: impl Into<String>) -> DatasetError {
    DatasetError::Decode {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn open_image(path: &Path) -> Result<image::DynamicImage, DatasetError> {
    let reader = image::ImageReader::open(path).map_err(|source| DatasetError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let reader = reader
        .with_guessed_format()
        .map_err(|source| DatasetError::Read {
            path: path.to_path_buf(),
            source,
        })?;
    reader
        .decode()
        .map_err(|err| decode_error(path, err.to_string()))
}

/// Decodes an image file to 8-bit grey (colour converted with OpenCV's weights).
pub fn decode_grey(path: &Path) -> Result<GreyImage, DatasetError> {
    grey_of(path, &open_image(path)?)
}

fn grey_of(path: &Path, image: &image::DynamicImage) -> Result<GreyImage, DatasetError> {
    use image::DynamicImage;
    let (width, height) = (image.width(), image.height());
    let pixels = match image {
        DynamicImage::ImageLuma8(grey) => grey.as_raw().clone(),
        DynamicImage::ImageRgb8(rgb) => rgb
            .as_raw()
            .chunks_exact(3)
            .map(|p| grey_from_rgb(p[0], p[1], p[2]))
            .collect(),
        DynamicImage::ImageRgba8(rgba) => rgba
            .as_raw()
            .chunks_exact(4)
            .map(|p| grey_from_rgb(p[0], p[1], p[2]))
            .collect(),
        DynamicImage::ImageLumaA8(grey) => grey.as_raw().chunks_exact(2).map(|p| p[0]).collect(),
        other => {
            return Err(decode_error(
                path,
                format!(
                    "expected an 8-bit grey or colour image, found {:?}",
                    other.color()
                ),
            ))
        }
    };
    Ok(GreyImage {
        width,
        height,
        pixels,
    })
}

fn rgb_of(path: &Path, image: &image::DynamicImage) -> Result<RgbImage, DatasetError> {
    use image::DynamicImage;
    match image {
        DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageLumaA8(_)
        | DynamicImage::ImageRgb8(_)
        | DynamicImage::ImageRgba8(_) => {
            let rgb = image.to_rgb8();
            Ok(RgbImage {
                width: rgb.width(),
                height: rgb.height(),
                pixels: rgb.into_raw(),
            })
        }
        other => Err(decode_error(
            path,
            format!(
                "expected an 8-bit grey or colour image, found {:?}",
                other.color()
            ),
        )),
    }
}

/// Decodes a 16-bit depth PNG to metres (`raw / depth_factor`, 0 stays 0).
pub fn decode_depth(path: &Path, depth_factor: f64) -> Result<DepthImage, DatasetError> {
    let image = open_image(path)?;
    let image::DynamicImage::ImageLuma16(depth) = image else {
        return Err(decode_error(
            path,
            format!(
                "expected a 16-bit grey depth image, found {:?}",
                image.color()
            ),
        ));
    };
    let scale = 1.0 / depth_factor;
    Ok(DepthImage {
        width: depth.width(),
        height: depth.height(),
        metres: depth
            .as_raw()
            .iter()
            .map(|&raw| (f64::from(raw) * scale) as f32)
            .collect(),
    })
}

/// Decodes one frame according to `options`.
pub fn decode_frame(entry: &FrameEntry, options: &FrameOptions) -> Result<Frame, DatasetError> {
    let image = open_image(&entry.image)?;
    let grey = grey_of(&entry.image, &image)?;
    let rgb = if options.rgb {
        Some(rgb_of(&entry.image, &image)?)
    } else {
        None
    };
    let right = match (&entry.right, options.right) {
        (Some(path), true) => Some(decode_grey(path)?),
        _ => None,
    };
    let depth = match (&entry.depth, options.depth) {
        (Some(path), true) => Some(decode_depth(path, options.depth_factor)?),
        _ => None,
    };
    Ok(Frame {
        index: entry.index,
        stamp: entry.stamp,
        grey,
        rgb,
        right,
        depth,
    })
}

/// Remaps a decoded image, naming the image file when its size does not fit the maps.
fn rectified(
    map: &RectificationMap,
    image: &GreyImage,
    path: &Path,
) -> Result<GreyImage, DatasetError> {
    map.remap(image).map_err(|err| DatasetError::Rectification {
        path: path.to_path_buf(),
        message: err.to_string(),
    })
}

/// [`decode_frame`], then the grey left and right images rectified with `rectifier` (the
/// colour image, when requested, stays raw).
pub fn decode_rectified_frame(
    entry: &FrameEntry,
    options: &FrameOptions,
    rectifier: &StereoRectifier,
) -> Result<Frame, DatasetError> {
    let mut frame = decode_frame(entry, options)?;
    frame.grey = rectified(&rectifier.left, &frame.grey, &entry.image)?;
    if let (Some(right), Some(path)) = (&frame.right, &entry.right) {
        frame.right = Some(rectified(&rectifier.right, right, path)?);
    }
    Ok(frame)
}

/// Iterator over decoded frames; a background thread decodes up to `prefetch` frames ahead.
/// Dropping the reader stops the thread after its current frame.
#[derive(Debug)]
pub struct FrameReader {
    receiver: Option<Receiver<Result<Frame, DatasetError>>>,
    worker: Option<JoinHandle<()>>,
    remaining: usize,
    first_image: Option<PathBuf>,
}

impl FrameReader {
    /// Starts decoding `frames` (e.g. [`super::Sequence::frames_for`]) in order.
    pub fn new(frames: Vec<FrameEntry>, options: FrameOptions) -> FrameReader {
        FrameReader::with_rectifier(frames, options, None)
    }

    /// [`FrameReader::new`], rectifying the grey images with `rectifier` when given
    /// ([`decode_rectified_frame`]).
    pub fn with_rectifier(
        frames: Vec<FrameEntry>,
        options: FrameOptions,
        rectifier: Option<Arc<StereoRectifier>>,
    ) -> FrameReader {
        let remaining = frames.len();
        let first_image = frames.first().map(|frame| frame.image.clone());
        let (sender, receiver) = sync_channel(options.prefetch.max(1));
        let worker = std::thread::spawn(move || {
            for entry in &frames {
                let result = match &rectifier {
                    Some(rectifier) => decode_rectified_frame(entry, &options, rectifier),
                    None => decode_frame(entry, &options),
                };
                let failed = result.is_err();
                if sender.send(result).is_err() || failed {
                    return;
                }
            }
        });
        FrameReader {
            receiver: Some(receiver),
            worker: Some(worker),
            remaining,
            first_image,
        }
    }

    /// The first image of the list (for messages), if any.
    pub fn first_image(&self) -> Option<&Path> {
        self.first_image.as_deref()
    }

    fn finish(&mut self) {
        self.receiver = None;
        if let Some(worker) = self.worker.take() {
            // A panic in the worker surfaces as DecoderStopped below; nothing else to do.
            let _ = worker.join();
        }
    }
}

impl Iterator for FrameReader {
    type Item = Result<Frame, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.remaining == 0 {
            self.finish();
            return None;
        }
        let received = self.receiver.as_ref()?.recv();
        match received {
            Ok(Ok(frame)) => {
                self.remaining -= 1;
                Some(Ok(frame))
            }
            Ok(Err(err)) => {
                self.remaining = 0;
                self.finish();
                Some(Err(err))
            }
            Err(_) => {
                self.remaining = 0;
                self.finish();
                Some(Err(DatasetError::DecoderStopped))
            }
        }
    }
}

impl Drop for FrameReader {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 64×48 colour gradient written as a JPEG file.
    fn write_jpeg(path: &Path) {
        let image = image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 5) as u8, 128])
        });
        image
            .save_with_format(path, image::ImageFormat::Jpeg)
            .expect("jpeg written");
    }

    #[test]
    fn jpeg_frames_decode_and_a_truncated_one_names_its_file() {
        let dir = std::env::temp_dir().join(format!("slamopt-jpeg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("frame.jpg");
        write_jpeg(&path);
        let grey = decode_grey(&path).expect("a JPEG frame decodes");
        assert_eq!((grey.width, grey.height), (64, 48));
        // Lossy, but close to OpenCV's grey of the gradient.
        let expected = grey_from_rgb(4 * 32, 5 * 24, 128);
        let got = grey.pixels[24 * 64 + 32];
        assert!(got.abs_diff(expected) <= 6, "{got} vs {expected}");
        let bytes = std::fs::read(&path).expect("read");
        let truncated = dir.join("truncated.jpeg");
        std::fs::write(&truncated, &bytes[..bytes.len() / 3]).expect("write");
        let error = decode_grey(&truncated).expect_err("truncated JPEG");
        assert!(error.to_string().contains("truncated.jpeg"), "{error}");
        let garbage = dir.join("garbage.jpg");
        std::fs::write(&garbage, [0xff, 0xd8, 0xff, 0x00, 0x13, 0x37]).expect("write");
        let error = decode_grey(&garbage).expect_err("not a JPEG");
        assert!(error.to_string().contains("garbage.jpg"), "{error}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn the_seven_scenes_jpeg_frames_decode() {
        let data = std::env::var("SLAMOPT_DATA").unwrap_or_else(|_| "../shared/data".into());
        let path = Path::new(&data).join("7scenes/kinect_office_600/rgb/1000.000000.jpg");
        if !path.is_file() {
            eprintln!("skipped: {} absent (set SLAMOPT_DATA)", path.display());
            return;
        }
        let grey = decode_grey(&path).expect("7-Scenes colour frame");
        assert_eq!((grey.width, grey.height), (640, 480));
        let mean = grey.pixels.iter().map(|p| f64::from(*p)).sum::<f64>() / 307_200.0;
        assert!((10.0..245.0).contains(&mean), "mean grey {mean}");
    }

    #[test]
    fn grey_weights_match_opencv_fixed_point() {
        assert_eq!(grey_from_rgb(255, 255, 255), 255);
        assert_eq!(grey_from_rgb(0, 0, 0), 0);
        // OpenCV: cvtColor of pure red / green / blue (RGB2GRAY) gives 76 / 150 / 29.
        assert_eq!(grey_from_rgb(255, 0, 0), 76);
        assert_eq!(grey_from_rgb(0, 255, 0), 150);
        assert_eq!(grey_from_rgb(0, 0, 255), 29);
    }
}
