# The unsup-branch workers. replicas = how many jobs can train this branch at once. A mutual job takes one
# worker of each branch, so for mutual sweeps keep this equal to the replicas of mdd-worker-sup.
# Scale with: kubectl -n mdd scale deployment/mdd-worker-unsup --replicas=N
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mdd-worker-unsup
  labels:
    app.kubernetes.io/name: mdd
    app.kubernetes.io/component: worker
    mdd/branch: unsup
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: mdd
      app.kubernetes.io/component: worker
      mdd/branch: unsup
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mdd
        app.kubernetes.io/component: worker
        mdd/branch: unsup
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # A worker stopped mid-job is replaced; the coordinator resumes the job from the newest checkpoint pair.
      terminationGracePeriodSeconds: 60
      containers:
        - name: worker
          image: mdd-depth
          imagePullPolicy: IfNotPresent
          args:
            - worker
            - --branch
            - unsup
            - --coordinator
            - http://mdd-coordinator:50051
            - --threads
            - $(MDD_THREADS)
            - --health-addr
            - 0.0.0.0:8081
            # A job's dataset and weight paths must resolve under /data here too, or the job is refused.
            - --data-root
            - /data
          env:
            # One training thread per CPU of the limit below (rounded up).
            - name: MDD_THREADS
              valueFrom:
                resourceFieldRef:
                  containerName: worker
                  resource: limits.cpu
                  divisor: "1"
            - name: MDD_TOKEN_FILE
              value: /var/run/secrets/mdd/token
            - name: RUST_LOG
              value: info
          ports:
            - name: health
              containerPort: 8081
          livenessProbe:
            httpGet:
              path: /healthz
              port: health
            initialDelaySeconds: 5
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # Ready = registered with the coordinator.
          readinessProbe:
            httpGet:
              path: /readyz
              port: health
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          # CPU training: requests = limits, so the threads get the cores they are sized for.
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
            limits:
              cpu: "4"
              memory: 16Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: token
              mountPath: /var/run/secrets/mdd
              readOnly: true
            - name: datasets
              mountPath: /data
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: token
          secret:
            secretName: mdd-token
            defaultMode: 0440
        # Same path as on the coordinator; see coordinator-statefulset.yaml.
        - name: datasets
          emptyDir: {}
        - name: tmp
          emptyDir: {}
