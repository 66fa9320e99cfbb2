//! The message definitions (`ros2msg`) of the three tank types and the JSON
//! schema of the Foxglove scene, as written into a recording, and the task
//! colours of the scene.

use serde_json::json;

pub(super) const STRING_MSG: &str = "string data\n";
pub(super) const INT32_MSG: &str = "int32 data\n";
pub(super) const SEP: &str =
    "================================================================================\n";

pub(super) fn pose_stamped_msg() -> String {
    let mut s = String::from("std_msgs/Header header\ngeometry_msgs/Pose pose\n");
    for (name, body) in [
        (
            "std_msgs/Header",
            "builtin_interfaces/Time stamp\nstring frame_id\n",
        ),
        ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
        (
            "geometry_msgs/Pose",
            "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
        ),
        ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
        (
            "geometry_msgs/Quaternion",
            "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
        ),
    ] {
        s.push_str(SEP);
        s.push_str("MSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(body);
    }
    s
}

/// A JSON schema for the subset of `foxglove.SceneUpdate` written here.
pub(super) fn scene_schema() -> String {
    let vec3 = json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let quat = json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"},
        "z": {"type": "number"}, "w": {"type": "number"}}});
    let color = json!({"type": "object", "properties": {
        "r": {"type": "number"}, "g": {"type": "number"},
        "b": {"type": "number"}, "a": {"type": "number"}}});
    let time = json!({"type": "object", "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}});
    let pose = json!({"type": "object", "properties": {"position": vec3, "orientation": quat}});
    let sphere = json!({"type": "object", "properties": {
        "pose": pose, "size": vec3, "color": color}});
    let line = json!({"type": "object", "properties": {
        "type": {"type": "integer"}, "pose": pose, "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": vec3}, "color": color,
        "colors": {"type": "array", "items": color},
        "indices": {"type": "array", "items": {"type": "integer"}}}});
    let any = json!({"type": "array", "items": {"type": "object"}});
    let kv = json!({"type": "array", "items": {"type": "object", "properties": {
        "key": {"type": "string"}, "value": {"type": "string"}}}});
    let entity = json!({"type": "object", "properties": {
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": time, "frame_locked": {"type": "boolean"}, "metadata": kv,
        "arrows": any, "cubes": any,
        "spheres": {"type": "array", "items": sphere},
        "cylinders": any,
        "lines": {"type": "array", "items": line},
        "triangles": any, "texts": any, "models": any}});
    json!({
        "title": "foxglove.SceneUpdate",
        "type": "object",
        "properties": {
            "deletions": any,
            "entities": {"type": "array", "items": entity},
        },
    })
    .to_string()
}

/// Colours of tasks 0, 1, 2, ... in the scene.
pub(super) const PALETTE: [[f32; 3]; 8] = [
    [0.12, 0.47, 0.71],
    [1.00, 0.50, 0.05],
    [0.17, 0.63, 0.17],
    [0.84, 0.15, 0.16],
    [0.58, 0.40, 0.74],
    [0.55, 0.34, 0.29],
    [0.89, 0.47, 0.76],
    [0.50, 0.50, 0.50],
];
