# The Zenoh router for deploy/local/containers.sh, on a machine that cannot pull the
# official eclipse/zenoh image: the zenohd that deploy/local/install-zenohd.sh installs
# (1.10.2, the version Cargo.lock pins), on the same Debian base as the services. Like
# the official image its entrypoint is zenohd itself, so compose's `command:` is
# zenohd's arguments. The build context is a folder holding only that binary.
FROM debian:bookworm-slim
COPY zenohd /usr/local/bin/zenohd
EXPOSE 7447
ENTRYPOINT ["/usr/local/bin/zenohd"]
