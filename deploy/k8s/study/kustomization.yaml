# A study too large for one machine, as a Kubernetes Indexed Job:
#
#   kubectl apply -k deploy/k8s/study
#   kubectl -n crosswalk wait --for=condition=complete --timeout=24h job/fleet-sim-study-merge
#
# (deploy/README.md, "Studies in parts"). Apart from deploy/kustomization.yaml, so that
# deploying the services starts no study. The images are the services' own.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: crosswalk
labels:
  - pairs:
      app.kubernetes.io/part-of: crosswalk
resources:
  - study.yaml
