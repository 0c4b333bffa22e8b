# GPU switch: the service with its workers on NVIDIA GPUs.   kubectl apply -k deploy/k8s/gpu
# Each worker asks for one nvidia.com/gpu (served by NVIDIA's device plugin or GPU operator), tolerates the
# usual GPU-node taint and runs the CUDA image (deploy/Dockerfile.cuda). The coordinator is unchanged.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../base
patches:
  - path: worker-gpu.yaml
    target:
      kind: Deployment
      labelSelector: app.kubernetes.io/component=worker
# Where the CUDA image is pushed: set newName to REGISTRY/mdd-depth-cuda and newTag to the pushed tag.
images:
  - name: mdd-depth-cuda
    newName: mdd-depth-cuda
    newTag: 0.1.0
