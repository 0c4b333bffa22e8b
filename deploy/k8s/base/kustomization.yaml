# The service's manifests, shared by the two variants: deploy/k8s (CPU workers) and deploy/k8s/gpu.
# Before the first apply, create the shared token (never committed):
#   mkdir -p deploy/k8s/base/secrets && openssl rand -hex 32 > deploy/k8s/base/secrets/token
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: mdd
labels:
  - pairs:
      app.kubernetes.io/part-of: mdd
resources:
  - namespace.yaml
  - coordinator-headless-service.yaml
  - coordinator-service.yaml
  - coordinator-statefulset.yaml
  - worker-sup-deployment.yaml
  - worker-unsup-deployment.yaml
configMapGenerator:
  - name: mdd-example-job
    files:
      - example-job.toml
# The bearer token of coordinator and workers (MDD_TOKEN_FILE points at its mounted file). The generated name
# carries a hash of the content, so changing the token rolls every pod.
secretGenerator:
  - name: mdd-token
    files:
      - token=secrets/token
# Where the image is pushed: set newName to REGISTRY/mdd-depth and newTag to the pushed tag.
images:
  - name: mdd-depth
    newName: mdd-depth
    newTag: 0.1.0
