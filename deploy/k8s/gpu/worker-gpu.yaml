# JSON patch (RFC 6902) applied to both worker Deployments by gpu/kustomization.yaml.
# One GPU per worker, so replicas = GPUs used per branch. The CPU figures cover data loading and the host side.
- op: replace
  path: /spec/template/spec/containers/0/image
  value: mdd-depth-cuda
- op: replace
  path: /spec/template/spec/containers/0/resources
  value:
    requests:
      cpu: "2"
      memory: 8Gi
      nvidia.com/gpu: 1
    limits:
      cpu: "4"
      memory: 16Gi
      nvidia.com/gpu: 1
- op: add
  path: /spec/template/spec/tolerations
  value:
    - key: nvidia.com/gpu
      operator: Exists
      effect: NoSchedule
# The worker trains on the CPU unless told otherwise: MDD_DEVICE is its --device.
- op: add
  path: /spec/template/spec/containers/0/env/-
  value:
    name: MDD_DEVICE
    value: cuda
