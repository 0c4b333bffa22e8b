# Everything of the service lives in one namespace. The pods meet the "restricted" Pod Security Standard
# (non-root, no privilege escalation, no capabilities, RuntimeDefault seccomp), so it is enforced.
apiVersion: v1
kind: Namespace
metadata:
  name: mdd
  labels:
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/warn: restricted
