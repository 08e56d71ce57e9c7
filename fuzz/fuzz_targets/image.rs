//! Arbitrary bytes into the image decoders of foreign logs (ROS 2 `sensor_msgs/msg/Image`
//! CDR, Foxglove raw image CDR and JSON): errors, never a panic or a huge allocation.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rcs_log::ros::{GrayFrame, ImageDecoder};

fuzz_target!(|data: &[u8]| {
    let mut out = GrayFrame::default();
    for d in [
        ImageDecoder::Ros2Image,
        ImageDecoder::FoxgloveCdr,
        ImageDecoder::FoxgloveJson,
    ] {
        if d.decode_into(data, &mut out).is_ok() {
            assert_eq!(out.data.len(), out.width as usize * out.height as usize);
        }
    }
});
