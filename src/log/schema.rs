//! `ros2msg` schema texts as rosbag2 writes them: the message's own `.msg` text, then
//! each message it depends on after a line of 80 `=` and a `MSG: pkg/Type` line, so that
//! Foxglove, `ros2 bag` and Rerun's MCAP importer can decode the CDR bodies.
//!
//! The `.msg` files live in `schemas/ros2/` (copied verbatim from ROS 2's
//! common_interfaces, plus rigidflow's own `rigidflow_msgs`).

/// Every definition rigidflow reads or writes, as `(pkg/Type, .msg text)`.
const DEFINITIONS: &[(&str, &str)] = &[
    (
        "builtin_interfaces/Time",
        include_str!("../../schemas/ros2/builtin_interfaces/msg/Time.msg"),
    ),
    (
        "std_msgs/Header",
        include_str!("../../schemas/ros2/std_msgs/msg/Header.msg"),
    ),
    (
        "sensor_msgs/Image",
        include_str!("../../schemas/ros2/sensor_msgs/msg/Image.msg"),
    ),
    (
        "sensor_msgs/CompressedImage",
        include_str!("../../schemas/ros2/sensor_msgs/msg/CompressedImage.msg"),
    ),
    (
        "sensor_msgs/CameraInfo",
        include_str!("../../schemas/ros2/sensor_msgs/msg/CameraInfo.msg"),
    ),
    (
        "sensor_msgs/PointCloud2",
        include_str!("../../schemas/ros2/sensor_msgs/msg/PointCloud2.msg"),
    ),
    (
        "sensor_msgs/PointField",
        include_str!("../../schemas/ros2/sensor_msgs/msg/PointField.msg"),
    ),
    (
        "sensor_msgs/RegionOfInterest",
        include_str!("../../schemas/ros2/sensor_msgs/msg/RegionOfInterest.msg"),
    ),
    (
        "geometry_msgs/Vector3",
        include_str!("../../schemas/ros2/geometry_msgs/msg/Vector3.msg"),
    ),
    (
        "geometry_msgs/Quaternion",
        include_str!("../../schemas/ros2/geometry_msgs/msg/Quaternion.msg"),
    ),
    (
        "geometry_msgs/Transform",
        include_str!("../../schemas/ros2/geometry_msgs/msg/Transform.msg"),
    ),
    (
        "geometry_msgs/TransformStamped",
        include_str!("../../schemas/ros2/geometry_msgs/msg/TransformStamped.msg"),
    ),
    (
        "tf2_msgs/TFMessage",
        include_str!("../../schemas/ros2/tf2_msgs/msg/TFMessage.msg"),
    ),
    (
        "rigidflow_msgs/PairStats",
        include_str!("../../schemas/ros2/rigidflow_msgs/msg/PairStats.msg"),
    ),
];

/// Schema name of `sensor_msgs/msg/Image`.
pub const IMAGE: &str = "sensor_msgs/msg/Image";
/// Schema name of `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
/// Schema name of `sensor_msgs/msg/PointCloud2`.
pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
/// Schema name of `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
/// Schema name of `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
/// Schema name of `geometry_msgs/msg/TransformStamped`.
pub const TRANSFORM_STAMPED: &str = "geometry_msgs/msg/TransformStamped";
/// Schema name of `rigidflow_msgs/msg/PairStats`.
pub const PAIR_STATS: &str = "rigidflow_msgs/msg/PairStats";

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
];

fn definition(short_name: &str) -> Option<&'static str> {
    DEFINITIONS
        .iter()
        .find(|(name, _)| *name == short_name)
        .map(|(_, text)| *text)
}

/// The message types a `.msg` text refers to, as `pkg/Type`, in field order.
fn dependencies(package: &str, text: &str) -> Vec<String> {
    let mut deps = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some(field_type) = line.split_whitespace().next() else {
            continue;
        };
        if line.contains('=') && !line.contains("[") && PRIMITIVES.contains(&field_type) {
            continue; // a constant
        }
        let base = field_type
            .split('[')
            .next()
            .unwrap_or(field_type)
            .split("<=")
            .next()
            .unwrap_or(field_type);
        if PRIMITIVES.contains(&base) {
            continue;
        }
        let full = match base {
            "Header" => "std_msgs/Header".to_string(),
            b if b.contains('/') => b.replace("/msg/", "/"),
            b => format!("{package}/{b}"),
        };
        if !deps.contains(&full) {
            deps.push(full);
        }
    }
    deps
}

/// The full `ros2msg` schema text of `schema_name` (`pkg/msg/Type`), with the
/// definitions of everything it depends on; `None` for a type rigidflow does not know.
pub fn ros2msg_definition(schema_name: &str) -> Option<String> {
    let short = schema_name.replace("/msg/", "/");
    let mut text = definition(&short)?.to_string();
    // Breadth-first over dependencies, each written once.
    let mut queue = vec![short.clone()];
    let mut seen = vec![short];
    while let Some(name) = (!queue.is_empty()).then(|| queue.remove(0)) {
        let package = name.split('/').next().unwrap_or("");
        let body = definition(&name)?;
        for dep in dependencies(package, body) {
            if seen.contains(&dep) {
                continue;
            }
            let dep_text = definition(&dep)?;
            text.push('\n');
            text.push_str(&"=".repeat(80));
            text.push_str("\nMSG: ");
            text.push_str(&dep);
            text.push('\n');
            text.push_str(dep_text);
            seen.push(dep.clone());
            queue.push(dep);
        }
    }
    Some(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_definition_carries_header_and_time() {
        let text = ros2msg_definition(IMAGE).unwrap();
        assert!(text.starts_with("# This message contains an uncompressed image"));
        let msgs: Vec<_> = text.lines().filter(|l| l.starts_with("MSG: ")).collect();
        assert_eq!(
            msgs,
            ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
        );
    }

    #[test]
    fn tf_definition_matches_the_one_rosbag2_wrote() {
        // The nav2 rosbag2 recording in shared/data lists these dependencies.
        let text = ros2msg_definition(TF_MESSAGE).unwrap();
        let msgs: Vec<_> = text.lines().filter(|l| l.starts_with("MSG: ")).collect();
        for want in [
            "MSG: geometry_msgs/TransformStamped",
            "MSG: geometry_msgs/Transform",
            "MSG: geometry_msgs/Vector3",
            "MSG: geometry_msgs/Quaternion",
            "MSG: std_msgs/Header",
            "MSG: builtin_interfaces/Time",
        ] {
            assert!(msgs.contains(&want), "{want} missing from {msgs:?}");
        }
        assert_eq!(msgs.len(), 6);
    }

    #[test]
    fn camera_info_and_pair_stats_resolve() {
        let ci = ros2msg_definition(CAMERA_INFO).unwrap();
        assert!(ci.contains("MSG: sensor_msgs/RegionOfInterest"));
        let ps = ros2msg_definition(PAIR_STATS).unwrap();
        assert!(ps.contains("MSG: builtin_interfaces/Time"));
        assert!(ros2msg_definition("nav_msgs/msg/Odometry").is_none());
    }
}
