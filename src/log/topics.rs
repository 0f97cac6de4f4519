//! Topic names and frame ids of rigidflow's data contract (ARCHITECTURE.md "Data contract").

/// Output: per pair, `mono8`, 255 = rigid (static scene), 0 = moving.
pub const RIGIDITY: &str = "/rigidflow/rigidity";
/// Output: per pair, `32FC2`, forward optical flow of frame t, pixels.
pub const OPTICAL_FLOW: &str = "/rigidflow/optical_flow";
/// Output: per pair, `32FC2`, ego-motion flow (equation 4).
pub const EGO_FLOW: &str = "/rigidflow/ego_flow";
/// Output: per pair, `32FC2`, projected scene flow (equation 5).
pub const PROJECTED_SCENE_FLOW: &str = "/rigidflow/projected_scene_flow";
/// Output: per pair, `32FC3`, 3D scene flow (equation 3), metres, NaN where unknown.
pub const SCENE_FLOW: &str = "/rigidflow/scene_flow";
/// Output: per pair, `TransformStamped`, the camera motion C1.
pub const CAMERA_MOTION: &str = "/rigidflow/camera_motion";
/// Output: per pair, `rigidflow_msgs/msg/PairStats`.
pub const STATS: &str = "/rigidflow/stats";

/// Output: per pair, `tf2_msgs/msg/TFMessage`, world → frame t+1's camera (and world →
/// frame t's at the first pair): the trajectory composed from the camera motions.
pub const TF: &str = "/tf";
/// Output: per pair, `sensor_msgs/msg/CameraInfo` of frame t's camera, beside the
/// images (viewers place the images in 3D with it).
pub const CAMERA_INFO: &str = "/rigidflow/camera_info";
/// Output: per pair, `sensor_msgs/msg/PointCloud2`, frame t's points (x, y, z, rigid,
/// scene_flow_x/y/z), every Nth pixel.
pub const POINTS: &str = "/rigidflow/points";
/// Output: per pair, `CompressedImage` (JPEG), the mask over frame t's colour image.
pub const RIGIDITY_IMAGE: &str = "/rigidflow/rigidity_overlay/compressed";
/// Output: per pair, `CompressedImage` (JPEG), the optical flow on the colour wheel.
pub const OPTICAL_FLOW_IMAGE: &str = "/rigidflow/optical_flow_color/compressed";
/// Output: per pair, `CompressedImage` (JPEG), the ego-motion flow on the colour wheel.
pub const EGO_FLOW_IMAGE: &str = "/rigidflow/ego_flow_color/compressed";
/// Output: per pair, `CompressedImage` (JPEG), the projected scene flow on the colour
/// wheel.
pub const PROJECTED_SCENE_FLOW_IMAGE: &str = "/rigidflow/projected_scene_flow_color/compressed";

/// Ground truth: per frame, `mono8`, 255 = static.
pub const GT_RIGIDITY: &str = "/gt/rigidity";
/// Ground truth: per pair (frame t's stamp), `32FC2`, forward flow of frame t.
pub const GT_OPTICAL_FLOW: &str = "/gt/optical_flow";
/// Ground truth: per pair (frame t's stamp), `32FC2`, flow of frame t+1 back to t.
pub const GT_OPTICAL_FLOW_BACKWARD: &str = "/gt/optical_flow_backward";
/// Ground truth: per pair (frame t's stamp), `mono8`, 255 = not visible in frame t+1.
pub const GT_OCCLUSION: &str = "/gt/occlusion";
/// Ground truth: per pair (frame t's stamp), `TransformStamped`, C1.
pub const GT_CAMERA_MOTION: &str = "/gt/camera_motion";

/// Frame id of frame t's camera in a camera-motion transform (the child: C1 maps its
/// coordinates into the parent's).
pub const CAMERA_T0_FRAME: &str = "camera_t";
/// Frame id of frame t+1's camera in a camera-motion transform (the parent).
pub const CAMERA_T1_FRAME: &str = "camera_t_plus_1";
