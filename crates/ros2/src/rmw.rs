//! rmw_zenoh's side of the wire (ros2/rmw_zenoh `docs/design.md`): the key expression of
//! a topic, the liveliness tokens that make a node, a publisher and a subscription
//! visible to `ros2 node list` and `ros2 topic info`, the QoS string in those tokens, and
//! the attachment every sample carries.

use std::fmt::Write;

use crate::msg::{dds_type_name, type_hash, MsgError};

/// The ROS 2 distribution a peer speaks: Humble puts no type hash in its keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Distro {
    /// Humble: the hash is the literal `TypeHashNotSupported`.
    Humble,
    /// Jazzy, and every later distribution: REP-2016's `RIHS01_` hash.
    Jazzy,
}

impl Distro {
    pub fn as_str(self) -> &'static str {
        match self {
            Distro::Humble => "humble",
            Distro::Jazzy => "jazzy",
        }
    }
}

/// What Humble writes where later distributions write the type hash.
pub const HUMBLE_TYPE_HASH: &str = "TypeHashNotSupported";

/// The type hash a `distro` peer puts in keys and tokens for `type_name` (`pkg/msg/Type`).
pub fn distro_type_hash(distro: Distro, type_name: &str) -> Result<String, MsgError> {
    match distro {
        Distro::Humble => Ok(HUMBLE_TYPE_HASH.to_owned()),
        Distro::Jazzy => type_hash(type_name),
    }
}

/// A topic name with its one leading and one trailing `/` removed; inner ones stay, as
/// the key's chunks.
fn strip_slashes(name: &str) -> &str {
    let name = name.strip_prefix('/').unwrap_or(name);
    name.strip_suffix('/').unwrap_or(name)
}

/// `/` as `%`, so that a name is one chunk of a token's key expression; an empty name is
/// `%` alone.
fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_owned()
    } else {
        name.replace('/', "%")
    }
}

/// The key expression a topic's samples travel on:
/// `<domain>/<topic without its outer slashes>/<pkg>::msg::dds_::<Type>_/<hash>`.
pub fn topic_key(domain: u32, topic: &str, type_name: &str, hash: &str) -> String {
    format!(
        "{domain}/{}/{}/{hash}",
        strip_slashes(topic),
        dds_type_name(type_name)
    )
}

/// Reliability, as ROS 2's QoS names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    Reliable,
    BestEffort,
}

/// Durability, as ROS 2's QoS names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    Volatile,
    TransientLocal,
}

/// The QoS of an endpoint, keep-last with a depth: all the controller uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliability: Reliability,
    pub durability: Durability,
    pub depth: u32,
}

/// rmw_zenoh's defaults, which its QoS string leaves out.
const DEFAULT_DEPTH: u32 = 42;

impl Qos {
    /// rmw_zenoh's compact form (`qos_to_keyexpr`):
    /// `rel:dur:hist,depth:deadline:lifespan:liveliness`, each field empty at its default
    /// (reliable, volatile, keep-last, depth 42, infinite times, automatic liveliness).
    pub fn token_string(&self) -> String {
        let reliability = match self.reliability {
            Reliability::Reliable => "",
            Reliability::BestEffort => "2",
        };
        let durability = match self.durability {
            Durability::Volatile => "",
            Durability::TransientLocal => "1",
        };
        let depth = if self.depth == DEFAULT_DEPTH || self.depth == 0 {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{reliability}:{durability}:,{depth}:,:,:,,")
    }
}

/// The kind of an endpoint's token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndpointKind {
    /// `MP`: a message publisher.
    Publisher,
    /// `MS`: a message subscription.
    Subscription,
}

impl EndpointKind {
    fn code(self) -> &'static str {
        match self {
            EndpointKind::Publisher => "MP",
            EndpointKind::Subscription => "MS",
        }
    }
}

/// A node as rmw_zenoh's graph knows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    pub domain: u32,
    /// The Zenoh session's id, as Zenoh prints it.
    pub session_zid: String,
    /// Unique within the session.
    pub node_id: u64,
    /// The SROS enclave, empty for none.
    pub enclave: String,
    /// `/car_1`, or empty for the root namespace.
    pub namespace: String,
    pub name: String,
}

impl Node {
    fn prefix(&self, entity_id: u64, kind: &str) -> String {
        let enclave = if self.enclave.is_empty() || self.enclave == "/" {
            "%".to_owned()
        } else {
            mangle(&self.enclave)
        };
        let namespace = if self.namespace.is_empty() || self.namespace == "/" {
            "%".to_owned()
        } else {
            mangle(&self.namespace)
        };
        format!(
            "@ros2_lv/{}/{}/{}/{entity_id}/{kind}/{enclave}/{namespace}/{}",
            self.domain, self.session_zid, self.node_id, self.name
        )
    }

    /// The node's own token (`NN`).
    pub fn token(&self) -> String {
        self.prefix(self.node_id, "NN")
    }

    /// A publisher's or subscription's token, for the fully qualified `topic`.
    pub fn endpoint_token(
        &self,
        entity_id: u64,
        kind: EndpointKind,
        topic: &str,
        type_name: &str,
        hash: &str,
        qos: &Qos,
    ) -> String {
        let mut token = self.prefix(entity_id, kind.code());
        let _ = write!(
            token,
            "/{}/{}/{}/{}",
            mangle(topic),
            dds_type_name(type_name),
            mangle(hash),
            qos.token_string()
        );
        token
    }
}

/// A publisher's id on the wire: rmw_zenoh's 16-byte GID.
pub type Gid = [u8; 16];

/// What rmw_zenoh attaches to every sample: the publisher's sequence number (from 1),
/// the source's wall clock in ns since the Unix epoch, and the publisher's GID.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    pub sequence_number: i64,
    pub source_timestamp_ns: i64,
    pub source_gid: Gid,
}

/// An attachment that is not one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("not an rmw_zenoh attachment (sequence number, source timestamp, publisher GID)")]
pub struct BadAttachment;

impl Attachment {
    /// zenoh-ext's serialization of `(i64, i64, [u8; 16])`, as rmw_zenoh writes it: the two
    /// numbers little-endian, the GID after its length (one byte, 16): 33 bytes.
    pub fn to_bytes(&self) -> zenoh::bytes::ZBytes {
        zenoh_ext::z_serialize(&(
            self.sequence_number,
            self.source_timestamp_ns,
            self.source_gid,
        ))
    }

    /// The attachment of a received sample.
    pub fn from_bytes(bytes: &zenoh::bytes::ZBytes) -> Result<Attachment, BadAttachment> {
        let (sequence_number, source_timestamp_ns, source_gid) =
            zenoh_ext::z_deserialize::<(i64, i64, Gid)>(bytes).map_err(|_| BadAttachment)?;
        Ok(Attachment {
            sequence_number,
            source_timestamp_ns,
            source_gid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STRING_HASH: &str =
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";

    #[test]
    fn topic_keys_are_design_mds_examples() {
        assert_eq!(
            topic_key(0, "/chatter", "std_msgs/msg/String", STRING_HASH),
            format!("0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(
            topic_key(0, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH),
            format!("0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(type_hash("std_msgs/msg/String").unwrap(), STRING_HASH);
    }

    #[test]
    fn tokens_are_design_mds_examples() {
        let listener = Node {
            domain: 2,
            session_zid: "aac3178e146ba6f1fc6e6a4085e77f21".to_owned(),
            node_id: 0,
            enclave: String::new(),
            namespace: String::new(),
            name: "listener".to_owned(),
        };
        assert_eq!(
            listener.token(),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        let qos = |depth| Qos {
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            depth,
        };
        assert_eq!(
            listener.endpoint_token(
                10,
                EndpointKind::Subscription,
                "/chatter",
                "std_msgs/msg/String",
                STRING_HASH,
                &qos(10)
            ),
            format!("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")
        );
        let talker = Node {
            session_zid: "8b20917502ee955ac4476e0266340d5c".to_owned(),
            name: "talker".to_owned(),
            ..listener
        };
        assert_eq!(
            talker.endpoint_token(
                10,
                EndpointKind::Publisher,
                "/chatter",
                "std_msgs/msg/String",
                STRING_HASH,
                &qos(7)
            ),
            format!("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,")
        );
    }

    #[test]
    fn namespaces_and_qos_mangle_as_rmw_zenoh_does() {
        let node = Node {
            domain: 0,
            session_zid: "d7946f690efd45934ec0abf7d2004b8c".to_owned(),
            node_id: 0,
            enclave: "/".to_owned(),
            namespace: "/car_1".to_owned(),
            name: "crosswalk_controller".to_owned(),
        };
        assert_eq!(
            node.token(),
            "@ros2_lv/0/d7946f690efd45934ec0abf7d2004b8c/0/0/NN/%/%car_1/crosswalk_controller"
        );
        let best_effort = Qos {
            reliability: Reliability::BestEffort,
            durability: Durability::Volatile,
            depth: 1,
        };
        assert_eq!(best_effort.token_string(), "2::,1:,:,:,,");
        let latched = Qos {
            reliability: Reliability::Reliable,
            durability: Durability::TransientLocal,
            depth: 1,
        };
        assert_eq!(latched.token_string(), ":1:,1:,:,:,,");
        let token = node.endpoint_token(
            1,
            EndpointKind::Publisher,
            "/car_1/crosswalk/command",
            "crosswalk_msgs/msg/AccelerationCommand",
            HUMBLE_TYPE_HASH,
            &best_effort,
        );
        assert_eq!(token, "@ros2_lv/0/d7946f690efd45934ec0abf7d2004b8c/0/1/MP/%/%car_1/crosswalk_controller/%car_1%crosswalk%command/crosswalk_msgs::msg::dds_::AccelerationCommand_/TypeHashNotSupported/2::,1:,:,:,,");
    }

    #[test]
    fn the_attachment_is_rmw_zenohs_33_bytes() {
        let attachment = Attachment {
            sequence_number: 1,
            source_timestamp_ns: 1_700_000_000_000_000_000,
            source_gid: std::array::from_fn(|i| i as u8),
        };
        let bytes = attachment.to_bytes();
        let raw = bytes.to_bytes();
        let mut expected = vec![1, 0, 0, 0, 0, 0, 0, 0];
        expected.extend_from_slice(&[0x00, 0x00, 0x2a, 0x36, 0xfe, 0x9c, 0x97, 0x17]);
        expected.push(16);
        expected.extend(0u8..16);
        assert_eq!(&raw[..], &expected[..]);
        assert_eq!(Attachment::from_bytes(&bytes), Ok(attachment));
        let short = zenoh::bytes::ZBytes::from(raw[..20].to_vec());
        assert_eq!(Attachment::from_bytes(&short), Err(BadAttachment));
        let labelled = zenoh_ext::z_serialize(&("sequence_number".to_owned(), 1i64));
        assert_eq!(Attachment::from_bytes(&labelled), Err(BadAttachment));
    }
}
