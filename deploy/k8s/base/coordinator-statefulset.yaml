# The coordinator: one replica (it owns the store: jobs, workers, metrics, checkpoint index, checkpoint
# blobs), on a PersistentVolumeClaim that outlives the pod, so a rescheduled coordinator resumes its jobs.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: mdd-coordinator
  labels:
    app.kubernetes.io/name: mdd
    app.kubernetes.io/component: coordinator
spec:
  serviceName: mdd-coordinator-pods
  # Never more than one: two coordinators would each schedule the same workers.
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: mdd
      app.kubernetes.io/component: coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mdd
        app.kubernetes.io/component: coordinator
      # /metrics, like the dashboard, needs the token (the Secret mdd-token) as a bearer header: give the
      # Prometheus job `authorization: {credentials_file: ...}`, or add --metrics-anonymous to the args.
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The volumes (store, token) are group-owned by 10001, so the unprivileged user can use them.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      terminationGracePeriodSeconds: 30
      containers:
        - name: coordinator
          image: mdd-depth
          imagePullPolicy: IfNotPresent
          # `args`, not `command`: the image's entrypoint (tini) stays PID 1.
          args:
            - coordinator
            - serve
            - --grpc-addr
            - 0.0.0.0:50051
            - --http-addr
            - 0.0.0.0:8080
            - --data-dir
            - /var/lib/mdd
            - --data-root
            - /data
          env:
            - name: MDD_TOKEN_FILE
              value: /var/run/secrets/mdd/token
            - name: RUST_LOG
              value: info
          ports:
            - name: grpc
              containerPort: 50051
            - name: http
              containerPort: 8080
          # Opening the store can take a while after an unclean stop; the liveness probe waits for this one.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: data
              mountPath: /var/lib/mdd
            - name: token
              mountPath: /var/run/secrets/mdd
              readOnly: true
            - name: example-job
              mountPath: /etc/mdd/jobs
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
        - name: example-job
          configMap:
            name: mdd-example-job
        # Datasets named by job specs (dataset.root) must exist at the same path on the coordinator (which
        # validates them) and on the workers (which read them). Empty here: deploy/README.md shows how to
        # put a KITTI volume in its place.
        - name: datasets
          emptyDir: {}
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: mdd
          app.kubernetes.io/component: coordinator
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            # Checkpoint blobs dominate: a full-width pair (both networks and the pose net, weights and Adam
            # moments in f32) is roughly 0.6 GB, estimated from the parameter counts; size for those kept.
            storage: 20Gi
