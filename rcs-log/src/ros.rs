//! Camera images from foreign logs: ROS 2 `sensor_msgs/msg/Image` in CDR (mono8, rgb8,
//! bgr8, mono16, rgba8, bgra8), Foxglove `RawImage` in JSON or CDR, decoded to an 8-bit
//! gray buffer that knows nothing of `rcs-vision`.
//!
//! ```no_run
//! let frames = rcs_log::ros::read_gray_frames("bag.mcap", "/camera/image", Default::default())?;
//! for f in &frames { println!("{}x{} at {} ns", f.width, f.height, f.stamp_ns); }
//! # Ok::<(), rcs_log::LogError>(())
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use crate::LogError;
use crate::reader::{Cur, ReadLimits};
use crate::schema::{CdrOut, base64_decode_into};
use crate::tools::read_messages;

/// Schema name of the ROS 2 image.
pub const ROS2_IMAGE: &str = "sensor_msgs/msg/Image";
/// Schema name of Foxglove's raw image in ROS 2 form.
pub const FOXGLOVE_ROS2_RAW_IMAGE: &str = "foxglove_msgs/msg/RawImage";
/// Largest image accepted (pixels), whatever a message says.
pub const MAX_PIXELS: u64 = 1 << 28;

/// The `ros2msg` definition of `sensor_msgs/msg/Image`, with its dependencies.
pub const ROS2_IMAGE_MSGDEF: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

/// An 8-bit gray frame with its stamp.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GrayFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The image's own stamp (header stamp), ns.
    pub stamp_ns: u64,
    /// The log time of the message, ns.
    pub log_time_ns: u64,
    /// The image's frame of reference (`header.frame_id`, `frame_id`).
    pub frame_id: String,
    /// Pixels, row-major, `width * height` bytes.
    pub data: Vec<u8>,
}

impl GrayFrame {
    /// Sets everything but the pixels and the log time, reusing `frame_id`'s buffer.
    fn set_header(&mut self, frame_id: &str, width: u32, height: u32, stamp_ns: u64) {
        self.frame_id.clear();
        self.frame_id.push_str(frame_id);
        self.width = width;
        self.height = height;
        self.stamp_ns = stamp_ns;
    }
}

/// A CDR reader: 4-byte encapsulation header, alignment relative to the body.
struct Cdr<'a> {
    c: Cur<'a>,
    big: bool,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Result<Self, String> {
        if b.len() < 4 {
            return Err("shorter than the CDR header".into());
        }
        let big = match b[1] {
            0x00 | 0x06 | 0x08 | 0x0a => true,
            0x01 | 0x07 | 0x09 | 0x0b => false,
            k => return Err(format!("unknown CDR encapsulation 0x{:02x}{k:02x}", b[0])),
        };
        Ok(Cdr {
            c: Cur::new(&b[4..]),
            big,
        })
    }
    fn align(&mut self, n: usize) -> Result<(), String> {
        let pad = (n - self.c.pos() % n) % n;
        self.c.take(pad).map(|_| ())
    }
    fn u8(&mut self) -> Result<u8, String> {
        self.c.u8()
    }
    fn u32(&mut self) -> Result<u32, String> {
        self.align(4)?;
        let v = self.c.u32()?;
        Ok(if self.big { v.swap_bytes() } else { v })
    }
    fn string(&mut self) -> Result<&'a str, String> {
        let n = self.u32()? as usize;
        let s = self.c.take(n)?;
        let s = s.strip_suffix(&[0]).unwrap_or(s);
        std::str::from_utf8(s).map_err(|_| "string is not UTF-8".to_string())
    }
    fn bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.c.take(n)
    }
}

/// Convert pixels of `encoding` to 8-bit gray into `out` (resized to `width * height`).
///
/// # Errors
/// On an unsupported encoding, a step shorter than a row, or too little data.
pub fn to_gray_into(
    encoding: &str,
    big_endian: bool,
    width: u32,
    height: u32,
    step: u32,
    data: &[u8],
    out: &mut Vec<u8>,
) -> Result<(), LogError> {
    let bad = |r: String| LogError::decode(format!("image ({encoding})"), r);
    let bpp: u64 = match encoding {
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" => 4,
        other => return Err(bad(format!("unsupported encoding {other:?}"))),
    };
    let (w, h, step) = (u64::from(width), u64::from(height), u64::from(step));
    if w * h > MAX_PIXELS {
        return Err(bad(format!("{width}x{height} exceeds {MAX_PIXELS} pixels")));
    }
    if step < w * bpp {
        return Err(bad(format!(
            "step {step} is shorter than a row ({} bytes)",
            w * bpp
        )));
    }
    let need = if h == 0 { 0 } else { step * (h - 1) + w * bpp };
    if (data.len() as u64) < need {
        return Err(bad(format!(
            "{} data bytes, {width}x{height} step {step} needs {need}",
            data.len()
        )));
    }
    let (w, h, step) = (w as usize, h as usize, step as usize);
    out.clear();
    out.resize(w * h, 0);
    for y in 0..h {
        let row = &data[y * step..y * step + w * bpp as usize];
        let dst = &mut out[y * w..(y + 1) * w];
        match encoding {
            "mono8" | "8UC1" => dst.copy_from_slice(row),
            "mono16" | "16UC1" => {
                for (d, p) in dst.iter_mut().zip(row.chunks_exact(2)) {
                    *d = if big_endian { p[0] } else { p[1] };
                }
            }
            _ => {
                let bgr = encoding.starts_with("bgr");
                for (d, p) in dst.iter_mut().zip(row.chunks_exact(bpp as usize)) {
                    let (r, g, b) = if bgr {
                        (p[2], p[1], p[0])
                    } else {
                        (p[0], p[1], p[2])
                    };
                    // ITU-R BT.601 luma in 8.8 fixed point, rounded.
                    *d = ((77 * u32::from(r) + 150 * u32::from(g) + 29 * u32::from(b) + 128) >> 8)
                        as u8;
                }
            }
        }
    }
    Ok(())
}

fn stamp(sec: u32, nsec: u32) -> u64 {
    // ROS time sec is int32; negative stamps clamp to 0.
    let sec = sec as i32;
    if sec < 0 {
        0
    } else {
        sec as u64 * 1_000_000_000 + u64::from(nsec)
    }
}

/// Decode a CDR `sensor_msgs/msg/Image` into `out`.
///
/// # Errors
/// On malformed CDR or an unsupported pixel encoding.
pub fn decode_ros2_image_into(cdr: &[u8], out: &mut GrayFrame) -> Result<(), LogError> {
    let r = (|| {
        let mut c = Cdr::new(cdr)?;
        let sec = c.u32()?;
        let nsec = c.u32()?;
        let frame = c.string()?;
        let height = c.u32()?;
        let width = c.u32()?;
        let encoding = c.string()?;
        let big = c.u8()? != 0;
        let step = c.u32()?;
        let data = c.bytes()?;
        Ok::<_, String>((
            stamp(sec, nsec),
            frame,
            height,
            width,
            encoding,
            big,
            step,
            data,
        ))
    })();
    let (st, frame, height, width, encoding, big, step, data) =
        r.map_err(|e| LogError::decode(ROS2_IMAGE, e))?;
    to_gray_into(encoding, big, width, height, step, data, &mut out.data)?;
    out.set_header(frame, width, height, st);
    Ok(())
}

/// Decode a CDR `foxglove_msgs/msg/RawImage` into `out`.
///
/// # Errors
/// On malformed CDR or an unsupported pixel encoding.
pub fn decode_foxglove_cdr_image_into(cdr: &[u8], out: &mut GrayFrame) -> Result<(), LogError> {
    let r = (|| {
        let mut c = Cdr::new(cdr)?;
        let sec = c.u32()?;
        let nsec = c.u32()?;
        let frame = c.string()?;
        let width = c.u32()?;
        let height = c.u32()?;
        let encoding = c.string()?;
        let step = c.u32()?;
        let data = c.bytes()?;
        Ok::<_, String>((stamp(sec, nsec), frame, height, width, encoding, step, data))
    })();
    let (st, frame, height, width, encoding, step, data) =
        r.map_err(|e| LogError::decode(FOXGLOVE_ROS2_RAW_IMAGE, e))?;
    to_gray_into(encoding, false, width, height, step, data, &mut out.data)?;
    out.set_header(frame, width, height, st);
    Ok(())
}

#[derive(serde::Deserialize)]
struct JsonTime {
    #[serde(default)]
    sec: u64,
    #[serde(default)]
    nsec: u64,
}

#[derive(serde::Deserialize)]
struct JsonRawImage {
    timestamp: Option<JsonTime>,
    #[serde(default)]
    frame_id: String,
    width: u32,
    height: u32,
    encoding: String,
    step: u32,
    data: String,
}

/// Decode a JSON `foxglove.RawImage` (base64 `data`) into `out`.
///
/// # Errors
/// On bad JSON, bad base64 or an unsupported pixel encoding.
pub fn decode_foxglove_json_image_into(json: &[u8], out: &mut GrayFrame) -> Result<(), LogError> {
    let m: JsonRawImage = serde_json::from_slice(json)
        .map_err(|e| LogError::decode("foxglove.RawImage", e.to_string()))?;
    let mut bytes = Vec::new();
    base64_decode_into(m.data.as_bytes(), &mut bytes)
        .map_err(|e| LogError::decode("foxglove.RawImage data", e))?;
    to_gray_into(
        &m.encoding,
        false,
        m.width,
        m.height,
        m.step,
        &bytes,
        &mut out.data,
    )?;
    out.frame_id = m.frame_id;
    out.width = m.width;
    out.height = m.height;
    out.stamp_ns = m.timestamp.map_or(0, |t| {
        t.sec.saturating_mul(1_000_000_000).saturating_add(t.nsec)
    });
    Ok(())
}

/// How messages of a channel decode to gray, from its schema and message encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageDecoder {
    /// `sensor_msgs/msg/Image`, CDR.
    Ros2Image,
    /// `foxglove_msgs/msg/RawImage`, CDR.
    FoxgloveCdr,
    /// `foxglove.RawImage`, JSON.
    FoxgloveJson,
}

impl ImageDecoder {
    /// The decoder for a channel, if its images are supported.
    pub fn for_channel(schema_name: &str, message_encoding: &str) -> Option<Self> {
        match (schema_name, message_encoding) {
            (ROS2_IMAGE | "sensor_msgs/Image", "cdr") => Some(ImageDecoder::Ros2Image),
            (FOXGLOVE_ROS2_RAW_IMAGE, "cdr") => Some(ImageDecoder::FoxgloveCdr),
            ("foxglove.RawImage", "json") => Some(ImageDecoder::FoxgloveJson),
            _ => None,
        }
    }
    /// Decode one message.
    ///
    /// # Errors
    /// As the decoders above.
    pub fn decode_into(self, data: &[u8], out: &mut GrayFrame) -> Result<(), LogError> {
        match self {
            ImageDecoder::Ros2Image => decode_ros2_image_into(data, out),
            ImageDecoder::FoxgloveCdr => decode_foxglove_cdr_image_into(data, out),
            ImageDecoder::FoxgloveJson => decode_foxglove_json_image_into(data, out),
        }
    }
}

/// Every image on `topic` of the log at `path`, as gray frames in log-time order.
///
/// # Errors
/// When the log is unreadable, the topic is absent (the error lists the topics), its
/// schema is not an image schema, or a message does not decode.
pub fn read_gray_frames(
    path: impl AsRef<Path>,
    topic: &str,
    limits: ReadLimits,
) -> Result<Vec<GrayFrame>, LogError> {
    let log = read_messages(path, limits)?;
    let Some(ch) = log.channel(topic) else {
        let topics: Vec<&str> = log.channels.values().map(|c| c.topic.as_str()).collect();
        return Err(LogError::decode(
            topic,
            format!("no such topic; the log has {topics:?}"),
        ));
    };
    let schema = log.schema_of(ch.id).map_or("", |s| s.name.as_str());
    let dec = ImageDecoder::for_channel(schema, &ch.message_encoding).ok_or_else(|| {
        LogError::decode(
            topic,
            format!(
                "schema {schema:?} with encoding {:?} is not a supported image",
                ch.message_encoding
            ),
        )
    })?;
    let mut msgs: Vec<_> = log.messages_on(topic).collect();
    msgs.sort_by_key(|m| m.log_time);
    let mut frames = Vec::with_capacity(msgs.len());
    for m in msgs {
        let mut f = GrayFrame {
            log_time_ns: m.log_time,
            ..GrayFrame::default()
        };
        dec.decode_into(&m.data, &mut f).map_err(|e| {
            LogError::decode(format!("{topic} at {} ns", m.log_time), e.to_string())
        })?;
        frames.push(f);
    }
    Ok(frames)
}

/// Encode a `sensor_msgs/msg/Image` in little-endian CDR into `out` (cleared first), in
/// the layout ROS 2 (and Foxglove's ROS 2 writer) produce.
#[allow(clippy::too_many_arguments)]
pub fn encode_ros2_image_cdr(
    stamp_ns: u64,
    frame_id: &str,
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    data: &[u8],
    out: &mut Vec<u8>,
) {
    let mut c = CdrOut::new(out);
    c.time(stamp_ns);
    c.string(frame_id);
    c.u32(height);
    c.u32(width);
    c.string(encoding);
    c.u8(0);
    c.u32(step);
    c.bytes(data);
}

/// Write mono8 frames `(stamp_ns, width, height, pixels)` as a ROS 2 bag in MCAP
/// (`sensor_msgs/msg/Image`, `ros2msg` schema, `cdr` messages, log time = stamp).
///
/// # Errors
/// When the file cannot be written.
pub fn write_ros2_image_bag(
    path: impl AsRef<Path>,
    topic: &str,
    frames: &[(u64, u32, u32, &[u8])],
) -> Result<(), LogError> {
    let path = path.as_ref();
    let file = std::fs::File::create(path).map_err(|e| LogError::io(path, e))?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(file))?;
    let sid = w.add_schema(ROS2_IMAGE, "ros2msg", ROS2_IMAGE_MSGDEF.as_bytes())?;
    let cid = w.add_channel(sid, topic, "cdr", &BTreeMap::new())?;
    let mut buf = Vec::new();
    for (i, &(t, width, height, px)) in frames.iter().enumerate() {
        encode_ros2_image_cdr(t, "camera", width, height, "mono8", width, px, &mut buf);
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: cid,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            &buf,
        )?;
    }
    w.finish()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_round_trip_and_conversions() {
        let px: Vec<u8> = (0..12).collect();
        let mut buf = Vec::new();
        encode_ros2_image_cdr(3_000_000_007, "cam", 4, 3, "mono8", 4, &px, &mut buf);
        let mut f = GrayFrame::default();
        decode_ros2_image_into(&buf, &mut f).unwrap();
        assert_eq!((f.width, f.height, f.stamp_ns), (4, 3, 3_000_000_007));
        assert_eq!(f.data, px);

        // rgb8 and bgr8 of the same colour give the same gray; white is 255.
        let mut g = Vec::new();
        to_gray_into("rgb8", false, 2, 1, 6, &[255, 255, 255, 10, 20, 30], &mut g).unwrap();
        let mut h = Vec::new();
        to_gray_into("bgr8", false, 2, 1, 6, &[255, 255, 255, 30, 20, 10], &mut h).unwrap();
        assert_eq!(g, h);
        assert_eq!(g[0], 255);
        // mono16 keeps the high byte, honouring endianness; step may pad rows.
        to_gray_into(
            "mono16",
            false,
            1,
            2,
            4,
            &[0x34, 0x12, 9, 9, 0xff, 0xab],
            &mut g,
        )
        .unwrap();
        assert_eq!(g, vec![0x12, 0xab]);
        to_gray_into("mono16", true, 1, 1, 2, &[0x12, 0x34], &mut g).unwrap();
        assert_eq!(g, vec![0x12]);
        assert!(to_gray_into("yuv422", false, 1, 1, 2, &[0, 0], &mut g).is_err());
        assert!(to_gray_into("mono8", false, 4, 4, 4, &[0; 15], &mut g).is_err());
        assert!(to_gray_into("mono8", false, 4, 4, 3, &[0; 16], &mut g).is_err());
    }

    #[test]
    fn truncated_cdr_is_an_error_not_a_panic() {
        let px = vec![7u8; 64];
        let mut buf = Vec::new();
        encode_ros2_image_cdr(1, "camera", 8, 8, "mono8", 8, &px, &mut buf);
        let mut f = GrayFrame::default();
        for n in 0..buf.len() {
            assert!(
                decode_ros2_image_into(&buf[..n], &mut f).is_err(),
                "prefix {n}"
            );
        }
    }
}
