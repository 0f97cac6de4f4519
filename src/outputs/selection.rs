//! Which messages `process`, `live` and `stage` write per pair (`--outputs LIST`): each
//! [`OutputKind`] is one topic of the data contract (ARCHITECTURE.md, "Data
//! contract"). The default keeps what users come for at full precision (mask, camera
//! motion, stats) plus the standard messages viewers draw (trajectory, point cloud,
//! rigidity overlay); the dense float fields of equations 3-5 are a name away.

use std::fmt;

use crate::log::topics;

/// One output of a pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum OutputKind {
    /// `mono8` mask, 255 rigid.
    Rigidity,
    /// `TransformStamped` C1.
    CameraMotion,
    /// `PairStats`.
    Stats,
    /// `/tf`: the composed camera trajectory.
    Trajectory,
    /// `CameraInfo` of frame t's camera (viewers place the images with it).
    CameraInfo,
    /// `PointCloud2` of frame t with rigidity and scene flow.
    Points,
    /// JPEG: the mask over the colour image.
    RigidityImage,
    /// JPEG: the optical flow on the colour wheel.
    OpticalFlowImage,
    /// JPEG: the ego-motion flow on the colour wheel.
    EgoFlowImage,
    /// JPEG: the projected scene flow on the colour wheel.
    ProjectedSceneFlowImage,
    /// `32FC2` optical flow.
    OpticalFlow,
    /// `32FC2` ego-motion flow (eq. 4).
    EgoFlow,
    /// `32FC2` projected scene flow (eq. 5).
    ProjectedSceneFlow,
    /// `32FC3` 3D scene flow (eq. 3).
    SceneFlow,
}

impl OutputKind {
    /// Every output, in the order they are written.
    pub const ALL: [OutputKind; 14] = [
        Self::Rigidity,
        Self::CameraMotion,
        Self::Stats,
        Self::Trajectory,
        Self::CameraInfo,
        Self::Points,
        Self::RigidityImage,
        Self::OpticalFlowImage,
        Self::EgoFlowImage,
        Self::ProjectedSceneFlowImage,
        Self::OpticalFlow,
        Self::EgoFlow,
        Self::ProjectedSceneFlow,
        Self::SceneFlow,
    ];

    /// The outputs written when `--outputs` is not given.
    pub const DEFAULT: [OutputKind; 7] = [
        Self::Rigidity,
        Self::CameraMotion,
        Self::Stats,
        Self::Trajectory,
        Self::CameraInfo,
        Self::Points,
        Self::RigidityImage,
    ];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rigidity => "rigidity",
            Self::CameraMotion => "camera_motion",
            Self::Stats => "stats",
            Self::Trajectory => "tf",
            Self::CameraInfo => "camera_info",
            Self::Points => "points",
            Self::RigidityImage => "rigidity_image",
            Self::OpticalFlowImage => "optical_flow_image",
            Self::EgoFlowImage => "ego_flow_image",
            Self::ProjectedSceneFlowImage => "projected_scene_flow_image",
            Self::OpticalFlow => "optical_flow",
            Self::EgoFlow => "ego_flow",
            Self::ProjectedSceneFlow => "projected_scene_flow",
            Self::SceneFlow => "scene_flow",
        }
    }

    /// The topic it is written on.
    pub fn topic(self) -> &'static str {
        match self {
            Self::Rigidity => topics::RIGIDITY,
            Self::CameraMotion => topics::CAMERA_MOTION,
            Self::Stats => topics::STATS,
            Self::Trajectory => topics::TF,
            Self::CameraInfo => topics::CAMERA_INFO,
            Self::Points => topics::POINTS,
            Self::RigidityImage => topics::RIGIDITY_IMAGE,
            Self::OpticalFlowImage => topics::OPTICAL_FLOW_IMAGE,
            Self::EgoFlowImage => topics::EGO_FLOW_IMAGE,
            Self::ProjectedSceneFlowImage => topics::PROJECTED_SCENE_FLOW_IMAGE,
            Self::OpticalFlow => topics::OPTICAL_FLOW,
            Self::EgoFlow => topics::EGO_FLOW,
            Self::ProjectedSceneFlow => topics::PROJECTED_SCENE_FLOW,
            Self::SceneFlow => topics::SCENE_FLOW,
        }
    }

    fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// True for the renderings and the cloud, which need frame t's colour or depth.
    pub fn needs_frame(self) -> bool {
        matches!(
            self,
            Self::Points
                | Self::CameraInfo
                | Self::RigidityImage
                | Self::OpticalFlowImage
                | Self::EgoFlowImage
                | Self::ProjectedSceneFlowImage
        )
    }
}

/// Named groups of outputs.
const GROUPS: [(&str, &[OutputKind]); 4] = [
    ("default", &OutputKind::DEFAULT),
    (
        "images",
        &[
            OutputKind::RigidityImage,
            OutputKind::OpticalFlowImage,
            OutputKind::EgoFlowImage,
            OutputKind::ProjectedSceneFlowImage,
        ],
    ),
    (
        "fields",
        &[
            OutputKind::OpticalFlow,
            OutputKind::EgoFlow,
            OutputKind::ProjectedSceneFlow,
            OutputKind::SceneFlow,
        ],
    ),
    ("all", &OutputKind::ALL),
];

/// A set of outputs, in [`OutputKind::ALL`]'s order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OutputSet {
    kinds: Vec<OutputKind>,
}

impl Default for OutputSet {
    fn default() -> Self {
        Self::of(&OutputKind::DEFAULT)
    }
}

impl OutputSet {
    /// The set of `kinds`.
    pub fn of(kinds: &[OutputKind]) -> Self {
        Self {
            kinds: OutputKind::ALL
                .into_iter()
                .filter(|k| kinds.contains(k))
                .collect(),
        }
    }

    /// Parses `--outputs`: comma-separated names and groups (`default`, `images`,
    /// `fields`, `all`), united in order; a name or group after a `-` is taken out
    /// (`all,-points`, `default,-rigidity_image,scene_flow`).
    pub fn parse(list: &str) -> Result<Self, String> {
        let mut kinds: Vec<OutputKind> = Vec::new();
        for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (remove, name) = match item.strip_prefix('-') {
                Some(rest) => (true, rest),
                None => (false, item),
            };
            let named: Vec<OutputKind> = match GROUPS.iter().find(|(g, _)| *g == name) {
                Some((_, group)) => group.to_vec(),
                None => vec![OutputKind::from_name(name).ok_or_else(|| {
                    format!(
                        "unknown output {name:?}; choose from {} or the groups {}",
                        OutputKind::ALL.map(OutputKind::name).join(", "),
                        GROUPS.map(|(g, _)| g).join(", ")
                    )
                })?],
            };
            if remove {
                kinds.retain(|k| !named.contains(k));
            } else {
                kinds.extend(named);
            }
        }
        if kinds.is_empty() {
            return Err(format!("--outputs {list:?} selects nothing"));
        }
        Ok(Self::of(&kinds))
    }

    /// True when `kind` is written.
    pub fn has(&self, kind: OutputKind) -> bool {
        self.kinds.contains(&kind)
    }

    /// The outputs, in writing order.
    pub fn kinds(&self) -> &[OutputKind] {
        &self.kinds
    }

    /// True when an output needs frame t's colour or depth at the writer.
    pub fn needs_frames(&self) -> bool {
        self.kinds.iter().any(|k| k.needs_frame())
    }
}

impl fmt::Display for OutputSet {
    /// The canonical list (names, comma-separated), which parses back to the same set.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = self.kinds.iter().map(|k| k.name()).collect();
        f.write_str(&names.join(","))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Groups unite, `-` takes out, the order of the list does not matter, the canonical
    /// form parses back, and a typo is refused with the choices.
    #[test]
    fn lists_parse_to_sets() {
        assert_eq!(OutputSet::parse("default").unwrap(), OutputSet::default());
        let all = OutputSet::parse("all").unwrap();
        assert_eq!(all.kinds().len(), OutputKind::ALL.len());
        let s = OutputSet::parse("scene_flow, rigidity").unwrap();
        assert_eq!(s.kinds(), [OutputKind::Rigidity, OutputKind::SceneFlow]);
        let s = OutputSet::parse("all,-images,-points").unwrap();
        assert!(!s.has(OutputKind::Points) && !s.has(OutputKind::RigidityImage));
        assert!(s.has(OutputKind::SceneFlow) && s.has(OutputKind::Trajectory));
        assert_eq!(OutputSet::parse(&s.to_string()).unwrap(), s);
        let err = OutputSet::parse("default,sceneflow").unwrap_err();
        assert!(
            err.contains("\"sceneflow\"") && err.contains("scene_flow"),
            "{err}"
        );
        assert!(OutputSet::parse("rigidity,-rigidity").is_err());
        // Every output has its own topic.
        let mut topics: Vec<&str> = OutputKind::ALL.iter().map(|k| k.topic()).collect();
        topics.sort();
        topics.dedup();
        assert_eq!(topics.len(), OutputKind::ALL.len());
    }
}
