//! The Foxglove schemas a recording's images and poses are written in, protobuf-encoded: the
//! messages, and the `FileDescriptorSet` each schema record carries so that a viewer decodes
//! them without knowing them beforehand (Foxglove, `mcap cat --json`). Field numbers are
//! Foxglove's (`foxglove/CompressedImage.proto`, `foxglove/PoseInFrame.proto`).

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{
    DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet, Timestamp,
};

/// `foxglove.CompressedImage`: a JPEG (or PNG, WebP) with its time and frame.
#[derive(Clone, PartialEq, Message)]
pub struct CompressedImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "4")]
    pub frame_id: String,
    #[prost(bytes = "bytes", tag = "2")]
    pub data: prost::bytes::Bytes,
    #[prost(string, tag = "3")]
    pub format: String,
}

/// `foxglove.RawImage`: uncompressed pixels (`rgba8` here), row by row.
#[derive(Clone, PartialEq, Message)]
pub struct RawImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "7")]
    pub frame_id: String,
    #[prost(fixed32, tag = "2")]
    pub width: u32,
    #[prost(fixed32, tag = "3")]
    pub height: u32,
    #[prost(string, tag = "4")]
    pub encoding: String,
    #[prost(fixed32, tag = "5")]
    pub step: u32,
    #[prost(bytes = "bytes", tag = "6")]
    pub data: prost::bytes::Bytes,
}

/// `foxglove.Vector3`.
#[derive(Clone, PartialEq, Message)]
pub struct Vector3 {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
    #[prost(double, tag = "3")]
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Clone, PartialEq, Message)]
pub struct Quaternion {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
    #[prost(double, tag = "3")]
    pub z: f64,
    #[prost(double, tag = "4")]
    pub w: f64,
}

/// `foxglove.Pose`.
#[derive(Clone, PartialEq, Message)]
pub struct Pose {
    #[prost(message, optional, tag = "1")]
    pub position: Option<Vector3>,
    #[prost(message, optional, tag = "2")]
    pub orientation: Option<Quaternion>,
}

/// `foxglove.PoseInFrame`: a camera's pose in the dome's frame.
#[derive(Clone, PartialEq, Message)]
pub struct PoseInFrame {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "2")]
    pub frame_id: String,
    #[prost(message, optional, tag = "3")]
    pub pose: Option<Pose>,
}

/// A schema record's name, encoding and data.
#[derive(Debug)]
pub struct Schema {
    pub name: String,
    pub encoding: &'static str,
    pub data: Vec<u8>,
}

/// `foxglove.CompressedImage`'s schema.
pub fn compressed_image() -> Schema {
    timestamped(
        "CompressedImage",
        vec![
            field("frame_id", 4, Type::String, None),
            field("data", 2, Type::Bytes, None),
            field("format", 3, Type::String, None),
        ],
    )
}

/// `foxglove.RawImage`'s schema.
pub fn raw_image() -> Schema {
    timestamped(
        "RawImage",
        vec![
            field("frame_id", 7, Type::String, None),
            field("width", 2, Type::Fixed32, None),
            field("height", 3, Type::Fixed32, None),
            field("encoding", 4, Type::String, None),
            field("step", 5, Type::Fixed32, None),
            field("data", 6, Type::Bytes, None),
        ],
    )
}

/// The schema of Foxglove message `name`: a `timestamp` (field 1) and `fields`, in a file of
/// its own that imports the timestamp's.
fn timestamped(name: &str, fields: Vec<FieldDescriptorProto>) -> Schema {
    let mut field_list = vec![timestamp_field()];
    field_list.extend(fields);
    let message = DescriptorProto {
        name: Some(name.into()),
        field: field_list,
        ..DescriptorProto::default()
    };
    let file = foxglove_file(
        &format!("foxglove/{name}.proto"),
        vec![message],
        vec!["google/protobuf/timestamp.proto"],
    );
    schema(format!("foxglove.{name}"), vec![timestamp_file(), file])
}

fn timestamp_field() -> FieldDescriptorProto {
    field(
        "timestamp",
        1,
        Type::Message,
        Some(".google.protobuf.Timestamp"),
    )
}

/// `foxglove.PoseInFrame`'s schema, with the `Pose`, `Vector3` and `Quaternion` it uses.
pub fn pose_in_frame() -> Schema {
    let doubles = |name: &str, axes: &[&str]| DescriptorProto {
        name: Some(name.into()),
        field: (1..)
            .zip(axes)
            .map(|(number, axis)| field(axis, number, Type::Double, None))
            .collect(),
        ..DescriptorProto::default()
    };
    let vector = foxglove_file(
        "foxglove/Vector3.proto",
        vec![doubles("Vector3", &["x", "y", "z"])],
        vec![],
    );
    let quaternion = foxglove_file(
        "foxglove/Quaternion.proto",
        vec![doubles("Quaternion", &["x", "y", "z", "w"])],
        vec![],
    );
    let pose = foxglove_file(
        "foxglove/Pose.proto",
        vec![DescriptorProto {
            name: Some("Pose".into()),
            field: vec![
                field("position", 1, Type::Message, Some(".foxglove.Vector3")),
                field(
                    "orientation",
                    2,
                    Type::Message,
                    Some(".foxglove.Quaternion"),
                ),
            ],
            ..DescriptorProto::default()
        }],
        vec!["foxglove/Quaternion.proto", "foxglove/Vector3.proto"],
    );
    let in_frame = foxglove_file(
        "foxglove/PoseInFrame.proto",
        vec![DescriptorProto {
            name: Some("PoseInFrame".into()),
            field: vec![
                timestamp_field(),
                field("frame_id", 2, Type::String, None),
                field("pose", 3, Type::Message, Some(".foxglove.Pose")),
            ],
            ..DescriptorProto::default()
        }],
        vec!["foxglove/Pose.proto", "google/protobuf/timestamp.proto"],
    );
    schema(
        "foxglove.PoseInFrame".into(),
        vec![timestamp_file(), vector, quaternion, pose, in_frame],
    )
}

/// A protobuf timestamp `ns` nanoseconds after the Unix epoch.
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp {
        seconds: i64::try_from(ns / 1_000_000_000).unwrap_or(i64::MAX),
        // Under 1e9: fits.
        nanos: i32::try_from(ns % 1_000_000_000).unwrap_or(0),
    }
}

fn schema(name: String, files: Vec<FileDescriptorProto>) -> Schema {
    Schema {
        name,
        encoding: "protobuf",
        data: FileDescriptorSet { file: files }.encode_to_vec(),
    }
}

fn field(name: &str, number: i32, kind: Type, type_name: Option<&str>) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(Label::Optional as i32),
        r#type: Some(kind as i32),
        type_name: type_name.map(Into::into),
        json_name: Some(name.into()),
        ..FieldDescriptorProto::default()
    }
}

fn foxglove_file(
    name: &str,
    messages: Vec<DescriptorProto>,
    dependencies: Vec<&str>,
) -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some(name.into()),
        package: Some("foxglove".into()),
        dependency: dependencies.into_iter().map(Into::into).collect(),
        message_type: messages,
        syntax: Some("proto3".into()),
        ..FileDescriptorProto::default()
    }
}

/// `google/protobuf/timestamp.proto`, which every timestamped Foxglove schema imports.
fn timestamp_file() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![DescriptorProto {
            name: Some("Timestamp".into()),
            field: vec![
                field("seconds", 1, Type::Int64, None),
                field("nanos", 2, Type::Int32, None),
            ],
            ..DescriptorProto::default()
        }],
        syntax: Some("proto3".into()),
        ..FileDescriptorProto::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_schema_is_a_descriptor_set_naming_its_message_and_every_import() {
        for (schema, message_file) in [
            (compressed_image(), "foxglove/CompressedImage.proto"),
            (raw_image(), "foxglove/RawImage.proto"),
            (pose_in_frame(), "foxglove/PoseInFrame.proto"),
        ] {
            let set = FileDescriptorSet::decode(schema.data.as_slice()).expect("a descriptor set");
            let names: Vec<&str> = set.file.iter().map(|f| f.name()).collect();
            assert!(names.contains(&message_file), "{names:?}");
            // Every import is in the set, before the file that imports it.
            for (i, file) in set.file.iter().enumerate() {
                for dependency in &file.dependency {
                    let at = names.iter().position(|n| n == dependency);
                    assert!(
                        at.is_some_and(|at| at < i),
                        "{dependency} for {}",
                        file.name()
                    );
                }
            }
        }
    }

    #[test]
    fn an_image_round_trips_with_foxgloves_field_numbers() {
        let image = CompressedImage {
            timestamp: Some(timestamp(1_500_000_000_250_000_000)),
            frame_id: "user-3".into(),
            data: prost::bytes::Bytes::from_static(b"\xff\xd8jpeg"),
            format: "jpeg".into(),
        };
        let bytes = image.encode_to_vec();
        // Field 2 (data) is length-delimited: tag byte (2 << 3) | 2.
        assert!(bytes.windows(2).any(|w| w == [0x12, 6]));
        assert_eq!(
            CompressedImage::decode(bytes.as_slice()).expect("decodes"),
            image
        );
        assert_eq!(
            image.timestamp.map(|t| (t.seconds, t.nanos)),
            Some((1_500_000_000, 250_000_000))
        );
    }
}
