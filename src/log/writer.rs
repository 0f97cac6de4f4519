//! Deterministic MCAP writing of ROS 2 messages: `ros2` profile, `ros2msg` schemas,
//! `cdr` bodies, chunked and indexed with a summary, optional zstd or lz4.
//!
//! Nothing host- or time-dependent goes into the file: the same calls give
//! byte-identical output. Output goes to `NAME.partial` and is renamed to `NAME` only
//! by [`LogWriter::finish`], so an interrupted run never leaves a file that looks whole
//! (a device or a pipe such as `/dev/null` is written in place instead).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;

use super::drop_behind::DropBehind;
use super::ros::{self, encode_cdr_into};
use super::schema::ros2msg_definition;
use super::LogError;
use crate::camera::Intrinsics;
use crate::frame::Plane;

/// Chunk compression of an output log.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OutputCompression {
    /// Uncompressed chunks (fastest to write and read).
    None,
    /// zstd chunks (smallest files).
    #[default]
    Zstd,
    /// lz4 chunks (fast, moderately small).
    Lz4,
}

/// Writes a ROS 2 MCAP log.
pub struct LogWriter {
    path: PathBuf,
    /// Where the log is written until it is finished (`None`: a device or pipe, written
    /// in place).
    partial_path: Option<PathBuf>,
    writer: Writer<BufWriter<DropBehind>>,
    channels: BTreeMap<String, u16>,
    sequences: BTreeMap<u16, u32>,
    messages: u64,
    /// The CDR body being written, kept between messages (see [`ros::encode_cdr_into`]).
    body: Vec<u8>,
}

/// The little-endian bytes of `values`: borrowed as they are on a little-endian machine
/// (no copy), converted on a big-endian one.
fn le_bytes(values: &[f32]) -> std::borrow::Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        std::borrow::Cow::Borrowed(bytemuck::cast_slice(values))
    } else {
        std::borrow::Cow::Owned(values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
}

fn mcap_err(path: &Path, e: mcap::McapError) -> LogError {
    // The mcap crate's message is generic ("I/O error from writing"); the cause (no
    // space left, file too large) is in its source chain.
    let mut detail = e.to_string();
    let mut source = std::error::Error::source(&e);
    while let Some(cause) = source {
        detail.push_str(&format!(": {cause}"));
        source = cause.source();
    }
    LogError::Write {
        path: path.to_path_buf(),
        detail,
    }
}

impl LogWriter {
    /// Starts writing `path` (through `path.partial` until [`LogWriter::finish`]), keeping
    /// what it writes in the page cache (a log that is read next: synth, import).
    pub fn create(path: &Path, compression: OutputCompression) -> Result<Self, LogError> {
        Self::create_with(path, compression, false)
    }

    /// [`LogWriter::create`] for a large output written front to back (process, live):
    /// its pages leave the page cache behind the writer ([`DropBehind`]).
    pub fn create_dropping_cache(
        path: &Path,
        compression: OutputCompression,
    ) -> Result<Self, LogError> {
        Self::create_with(path, compression, true)
    }

    fn create_with(
        path: &Path,
        compression: OutputCompression,
        drop_behind: bool,
    ) -> Result<Self, LogError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |cause| LogError::Io { path, cause }
        };
        if path.is_dir() {
            return Err(io(path)(std::io::Error::new(
                std::io::ErrorKind::IsADirectory,
                "the output is a directory; name a file",
            )));
        }
        // A device or pipe (`/dev/null`, `/dev/full`) is written in place: renaming a
        // `.partial` file over it would replace the device with a regular file.
        let special = std::fs::metadata(path).is_ok_and(|m| !m.file_type().is_file());
        let (file, partial_path) = if special {
            let file = std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io(path))?;
            (file, None)
        } else {
            let mut partial = path.as_os_str().to_owned();
            partial.push(".partial");
            let partial_path = PathBuf::from(partial);
            (
                File::create(&partial_path).map_err(io(&partial_path))?,
                Some(partial_path),
            )
        };
        let drop_behind = drop_behind && !special;
        let options = WriteOptions::new()
            .profile("ros2")
            .library(concat!("rigidflow ", env!("CARGO_PKG_VERSION")))
            .compression(match compression {
                OutputCompression::None => None,
                OutputCompression::Zstd => Some(Compression::Zstd),
                OutputCompression::Lz4 => Some(Compression::Lz4),
            })
            .chunk_size(Some(4 << 20));
        // zstd level 1 instead of the default 3: the float motion fields barely compress
        // either way (same size measured), and writing a 640×480 pair is ~17 % faster.
        let options = match compression {
            OutputCompression::Zstd => options.compression_level(1),
            _ => options,
        };
        let writer = options
            .create(BufWriter::with_capacity(
                1 << 20,
                DropBehind::new(file, drop_behind),
            ))
            .map_err(|e| mcap_err(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            partial_path,
            writer,
            channels: BTreeMap::new(),
            sequences: BTreeMap::new(),
            messages: 0,
            body: Vec::new(),
        })
    }

    /// The final path of the log.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages written so far.
    pub fn message_count(&self) -> u64 {
        self.messages
    }

    fn channel(&mut self, topic: &str, schema_name: &str) -> Result<u16, LogError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let text = ros2msg_definition(schema_name).ok_or_else(|| LogError::Write {
            path: self.path.clone(),
            detail: format!("no message definition for schema {schema_name}"),
        })?;
        let schema_id = self
            .writer
            .add_schema(schema_name, "ros2msg", text.as_bytes())
            .map_err(|e| mcap_err(&self.path, e))?;
        let id = self
            .writer
            .add_channel(schema_id, topic, "cdr", &BTreeMap::new())
            .map_err(|e| mcap_err(&self.path, e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message on `topic` (registering its channel and schema on first use),
    /// with log and publish time `stamp_ns`.
    pub fn write<T: Serialize>(
        &mut self,
        topic: &str,
        schema_name: &str,
        stamp_ns: u64,
        message: &T,
    ) -> Result<(), LogError> {
        let channel_id = self.channel(topic, schema_name)?;
        encode_cdr_into(message, &mut self.body).map_err(|e| LogError::Write {
            path: self.path.clone(),
            detail: format!("encoding a message for {topic}: {e}"),
        })?;
        let seq = self.sequences.entry(channel_id).or_insert(0);
        let header = MessageHeader {
            channel_id,
            sequence: *seq,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        *seq = seq.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, &self.body)
            .map_err(|e| mcap_err(&self.path, e))?;
        self.messages += 1;
        Ok(())
    }

    /// Writes a `sensor_msgs/msg/Image` whose pixels are the little-endian bytes of
    /// `plane`, `channels` values per pixel of `bytes_per_value` bytes each.
    pub fn write_image_bytes(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        encoding: &str,
        (width, height): (usize, usize),
        data: &[u8],
    ) -> Result<(), LogError> {
        let step = data.len() / height.max(1);
        let msg = ros::Image {
            header: header(stamp_ns, frame_id),
            height: height as u32,
            width: width as u32,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: step as u32,
            data: data.into(),
        };
        self.write(topic, super::schema::IMAGE, stamp_ns, &msg)
    }

    /// Writes a colour plane as `rgb8`.
    pub fn write_rgb8(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        plane: &Plane<[u8; 3]>,
    ) -> Result<(), LogError> {
        self.write_image_bytes(
            topic,
            stamp_ns,
            frame_id,
            "rgb8",
            (plane.width, plane.height),
            bytemuck::cast_slice(&plane.data),
        )
    }

    /// Writes a byte mask as `mono8`.
    pub fn write_mono8(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        plane: &Plane<u8>,
    ) -> Result<(), LogError> {
        self.write_image_bytes(
            topic,
            stamp_ns,
            frame_id,
            "mono8",
            (plane.width, plane.height),
            &plane.data,
        )
    }

    /// Writes a float plane with `N` channels as `32FC{N}`.
    pub fn write_f32<const N: usize>(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        plane: &Plane<[f32; N]>,
    ) -> Result<(), LogError> {
        let encoding = format!("32FC{N}");
        self.write_image_bytes(
            topic,
            stamp_ns,
            frame_id,
            &encoding,
            (plane.width, plane.height),
            &le_bytes(bytemuck::cast_slice(&plane.data)),
        )
    }

    /// Writes depth in metres as `32FC1` (0 = invalid).
    pub fn write_depth_32fc1(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        depth_m: &Plane<f32>,
    ) -> Result<(), LogError> {
        self.write_image_bytes(
            topic,
            stamp_ns,
            frame_id,
            "32FC1",
            (depth_m.width, depth_m.height),
            &le_bytes(&depth_m.data),
        )
    }

    /// Writes depth in metres as `16UC1` millimetres (rounded; 0 = invalid, values above
    /// 65.535 m saturate).
    pub fn write_depth_16uc1(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        depth_m: &Plane<f32>,
    ) -> Result<(), LogError> {
        let data: Vec<u8> = depth_m
            .data
            .iter()
            .flat_map(|&d| ((d * 1000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes())
            .collect();
        self.write_image_bytes(
            topic,
            stamp_ns,
            frame_id,
            "16UC1",
            (depth_m.width, depth_m.height),
            &data,
        )
    }

    /// Writes a `sensor_msgs/msg/CameraInfo` for an undistorted pinhole camera.
    pub fn write_camera_info(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        (width, height): (usize, usize),
        k: &Intrinsics,
    ) -> Result<(), LogError> {
        let msg = camera_info(stamp_ns, frame_id, (width, height), k);
        self.write(topic, super::schema::CAMERA_INFO, stamp_ns, &msg)
    }

    /// Writes a `geometry_msgs/msg/TransformStamped` mapping `child` coordinates into
    /// `parent` coordinates.
    pub fn write_transform_stamped(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        parent: &str,
        child: &str,
        parent_from_child: &crate::camera::Se3,
    ) -> Result<(), LogError> {
        let msg = transform_stamped(stamp_ns, parent, child, parent_from_child);
        self.write(topic, super::schema::TRANSFORM_STAMPED, stamp_ns, &msg)
    }

    /// Writes a `tf2_msgs/msg/TFMessage` with one transform.
    pub fn write_tf(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        parent: &str,
        child: &str,
        parent_from_child: &crate::camera::Se3,
    ) -> Result<(), LogError> {
        let msg = ros::TfMessage {
            transforms: vec![transform_stamped(
                stamp_ns,
                parent,
                child,
                parent_from_child,
            )],
        };
        self.write(topic, super::schema::TF_MESSAGE, stamp_ns, &msg)
    }

    /// Writes a metadata record `name` with `entries` (indexed in the summary).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: &BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: entries.clone(),
            })
            .map_err(|e| mcap_err(&self.path, e))
    }

    /// Writes a `sensor_msgs/msg/CompressedImage` holding `data` in `format` (`jpeg`,
    /// `png`).
    pub fn write_compressed_image(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        format: &str,
        data: &[u8],
    ) -> Result<(), LogError> {
        let msg = ros::CompressedImage {
            header: header(stamp_ns, frame_id),
            format: format.into(),
            data: data.into(),
        };
        self.write(topic, super::schema::COMPRESSED_IMAGE, stamp_ns, &msg)
    }

    /// Closes the chunk being written (if any), so the next message starts a new one.
    /// A writer keeps topics that readers take separately, such as a synth log's sensor
    /// streams and its much larger ground truth, in chunks of their own: a reader of one
    /// group then skips the other's chunks unread (see `LogReader::messages_of`).
    pub fn end_chunk(&mut self) -> Result<(), LogError> {
        self.writer.flush().map_err(|e| mcap_err(&self.path, e))
    }

    /// Finishes the summary and index, flushes, and moves the file to its final name. If
    /// that fails (a full disk), the partial file is removed: it could never be read.
    pub fn finish(self) -> Result<PathBuf, LogError> {
        let partial = self.partial_path.clone();
        let finished = self.finish_in_place();
        if let (Err(_), Some(partial)) = (&finished, partial) {
            let _ = std::fs::remove_file(partial);
        }
        finished
    }

    fn finish_in_place(mut self) -> Result<PathBuf, LogError> {
        self.writer.finish().map_err(|e| mcap_err(&self.path, e))?;
        let buf = self.writer.into_inner();
        let file = buf.into_inner().map_err(|e| LogError::Io {
            path: self
                .partial_path
                .clone()
                .unwrap_or_else(|| self.path.clone()),
            cause: e.into_error(),
        })?;
        let Some(partial_path) = &self.partial_path else {
            // A device or pipe: written in place, nothing to sync or rename.
            return Ok(self.path);
        };
        file.get_ref().sync_all().map_err(|cause| LogError::Io {
            path: partial_path.clone(),
            cause,
        })?;
        std::fs::rename(partial_path, &self.path).map_err(|cause| LogError::Io {
            path: self.path.clone(),
            cause,
        })?;
        Ok(self.path)
    }

    /// Drops an unfinished log: removes the partial file.
    pub fn abandon(self) {
        let partial = self.partial_path.clone();
        drop(self);
        if let Some(partial) = partial {
            let _ = std::fs::remove_file(partial);
        }
    }
}

/// A `std_msgs/msg/Header`.
pub fn header(stamp_ns: u64, frame_id: &str) -> ros::Header<'static> {
    ros::Header {
        stamp: ros::Time::from_ns(stamp_ns),
        frame_id: frame_id.to_string().into(),
    }
}

/// The `CameraInfo` of an undistorted pinhole camera.
pub fn camera_info(
    stamp_ns: u64,
    frame_id: &str,
    (width, height): (usize, usize),
    k: &Intrinsics,
) -> ros::CameraInfo<'static> {
    ros::CameraInfo {
        header: header(stamp_ns, frame_id),
        height: height as u32,
        width: width as u32,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 0,
        binning_y: 0,
        roi: ros::RegionOfInterest::default(),
    }
}

/// A `TransformStamped` from an SE(3).
pub fn transform_stamped(
    stamp_ns: u64,
    parent: &str,
    child: &str,
    parent_from_child: &crate::camera::Se3,
) -> ros::TransformStamped<'static> {
    let t = parent_from_child.translation.vector;
    let q = parent_from_child.rotation.quaternion();
    ros::TransformStamped {
        header: header(stamp_ns, parent),
        child_frame_id: child.to_string().into(),
        transform: ros::Transform {
            translation: ros::Vector3 {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            rotation: ros::Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        },
    }
}
