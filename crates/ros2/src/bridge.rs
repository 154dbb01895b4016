//! zenoh-bridge-ros2dds's side of the wire: a DDS topic `/a/b` travels on the key `a/b`,
//! under the bridge's `namespace` option when it has one, as the raw CDR sample (header
//! included) with no attachment and no type in the key.

/// The key of `topic` behind a bridge started with `namespace` (`/` or empty: none).
pub fn topic_key(namespace: &str, topic: &str) -> String {
    let topic = topic.strip_prefix('/').unwrap_or(topic);
    let namespace = namespace.trim_matches('/');
    if namespace.is_empty() {
        topic.to_owned()
    } else {
        format!("{namespace}/{topic}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_the_bridges() {
        assert_eq!(
            topic_key("/", "/car_1/crosswalk/command"),
            "car_1/crosswalk/command"
        );
        assert_eq!(
            topic_key("/robotA", "/car_1/crosswalk/command"),
            "robotA/car_1/crosswalk/command"
        );
        assert_eq!(topic_key("", "/chatter"), "chatter");
    }
}
