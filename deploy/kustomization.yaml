# The Kubernetes deployment: `kubectl apply -k deploy` (see deploy/README.md).
#
# It sits here, above deploy/k8s/, so that the ConfigMaps are generated from
# deploy/zenoh/ themselves (kustomize reads no file outside its own folder): there
# is no copy of the Zenoh configuration to drift. The generated names carry a hash of the
# content, and kustomize rewrites the Deployments' references to them, so a changed
# configuration rolls the pods.
#
# The Secret `crosswalk-zenoh` (the Zenoh passwords) is not here: the operator creates it
# (deploy/README.md), and it is never committed.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: crosswalk
labels:
  - pairs:
      app.kubernetes.io/part-of: crosswalk
resources:
  - k8s/namespace.yaml
  - k8s/zenoh-router.yaml
  - k8s/controllers.yaml
  - k8s/fleet-sim-bench.yaml
configMapGenerator:
  - name: zenoh-router-config
    files:
      - router.json5=zenoh/router.json5
  # The client's endpoint `tcp/zenoh-router:7447` is the router's Service in the same
  # namespace, as it is the router's service name in compose.
  - name: zenoh-client-config
    files:
      - zenoh.json5=zenoh/client.json5
      - fleet.toml=zenoh/fleet.toml
