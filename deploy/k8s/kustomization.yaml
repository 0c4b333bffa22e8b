# The service on a Kubernetes cluster with CPU workers:   kubectl apply -k deploy/k8s
# The GPU switch is the other variant of the same base:    kubectl apply -k deploy/k8s/gpu
# (base/ holds the manifests; base/kustomization.yaml says how to create the token first.)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - base
