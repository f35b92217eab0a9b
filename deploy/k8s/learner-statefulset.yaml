# The learner: one replica with its own volume for the run directory (/runs/main: config,
# checkpoint, newest policy bundle). When the pod is rescheduled it gets the same volume back
# and resumes from the checkpoint there.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: stride-learner
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: learner
spec:
  # One learner per run: actors all feed the same PPO batches.
  replicas: 1
  serviceName: stride-learner
  selector:
    matchLabels:
      app.kubernetes.io/name: stride
      app.kubernetes.io/component: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: stride
        app.kubernetes.io/component: learner
    spec:
      # SIGTERM lets the learner write its checkpoint and stop cleanly before SIGKILL.
      terminationGracePeriodSeconds: 30
      # No STRIDE_LEARNER_* service variables in the environment.
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Makes the volume writable by the image's non-root user.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: learner
          image: stride:latest
          imagePullPolicy: IfNotPresent
          args: ["learner", "--listen", "0.0.0.0:50051", "--run-dir", "/runs/main"]
          env:
            - name: STRIDE_TOKEN
              valueFrom:
                secretKeyRef:
                  name: stride-token
                  key: token
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
          # PPO updates run on one thread (~372k samples x epochs per second per core) beside
          # the gRPC ingest; about 45 MiB resident with the default preset.
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              memory: 1Gi
          # Kubernetes' own gRPC probes against grpc.health.v1, which needs no token. The
          # empty service name "" is the server as a whole (SERVING while it answers);
          # stride.v1.Learner turns NOT_SERVING as soon as shutdown starts, so readiness
          # takes the learner out of the Service before it stops. (With --tls-cert these
          # probes cannot connect: use tcpSocket probes then.)
          startupProbe:
            grpc:
              port: 50051
              service: stride.v1.Learner
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
              service: stride.v1.Learner
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
              service: ""
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          volumeMounts:
            - name: runs
              mountPath: /runs
            # The root file system is read-only; scratch files go here.
            - name: tmp
              mountPath: /tmp
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: runs
        labels:
          app.kubernetes.io/name: stride
          app.kubernetes.io/component: learner
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            # Policy bundles and checkpoints of the default preset are small; this leaves
            # room for many runs.
            storage: 1Gi
