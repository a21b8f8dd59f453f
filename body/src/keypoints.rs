//! How the 23 Anny keypoints (COCO-17 then 6 foot points) correspond to the 2D/3D detectors
//! Troupe uses. "left" is the person's left (+X in the body frame).

/// MoveNet's 17 COCO keypoints are Anny's first 17, in the same order: entry `i` is the Anny
/// keypoint index of COCO keypoint `i` (nose, left_eye, right_eye, left_ear, right_ear,
/// left_shoulder, right_shoulder, left_elbow, right_elbow, left_wrist, right_wrist, left_hip,
/// right_hip, left_knee, right_knee, left_ankle, right_ankle).
pub const COCO17_FROM_ANNY: [usize; 17] =
    [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16];

/// For each of BlazePose's 33 landmarks, the Anny keypoint at the same anatomical place, if any.
/// Eyes inner/outer, mouth corners and the hand points (pinky, index, thumb) have none;
/// `left_foot_index` (31) and `right_foot_index` (32) are the big-toe tips. BlazePose's hips
/// are trained on a different convention than COCO's; treat the hip correspondence as
/// approximate (a few centimetres) when fitting to BlazePose alone.
pub const BLAZEPOSE_FROM_ANNY: [Option<usize>; 33] = [
    Some(0),  // 0 nose
    None,     // 1 left_eye_inner
    Some(1),  // 2 left_eye
    None,     // 3 left_eye_outer
    None,     // 4 right_eye_inner
    Some(2),  // 5 right_eye
    None,     // 6 right_eye_outer
    Some(3),  // 7 left_ear
    Some(4),  // 8 right_ear
    None,     // 9 mouth_left
    None,     // 10 mouth_right
    Some(5),  // 11 left_shoulder
    Some(6),  // 12 right_shoulder
    Some(7),  // 13 left_elbow
    Some(8),  // 14 right_elbow
    Some(9),  // 15 left_wrist
    Some(10), // 16 right_wrist
    None,     // 17 left_pinky
    None,     // 18 right_pinky
    None,     // 19 left_index
    None,     // 20 right_index
    None,     // 21 left_thumb
    None,     // 22 right_thumb
    Some(11), // 23 left_hip
    Some(12), // 24 right_hip
    Some(13), // 25 left_knee
    Some(14), // 26 right_knee
    Some(15), // 27 left_ankle
    Some(16), // 28 right_ankle
    Some(21), // 29 left_heel
    Some(22), // 30 right_heel
    Some(17), // 31 left_foot_index (big toe)
    Some(18), // 32 right_foot_index (big toe)
];
