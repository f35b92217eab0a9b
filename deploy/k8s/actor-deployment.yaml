# Actors: stateless workers that step 8 env copies each with the current policy and stream
# rollouts to the learner. Scale with
#   kubectl scale deployment/stride-actor --replicas=N
# An actor retries with capped backoff until the learner answers, so start order does not
# matter. Actors serve nothing, so they have no probes: an actor that fails exits non-zero
# and the Deployment restarts it. When the learner reports the run finished an actor exits
# 0 and is restarted all the same (it exits again at once): scale to 0 when a run is done.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: stride-actor
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: actor
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/name: stride
      app.kubernetes.io/component: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: stride
        app.kubernetes.io/component: actor
    spec:
      # SIGTERM lets an actor deregister from the learner before SIGKILL.
      terminationGracePeriodSeconds: 30
      # No STRIDE_LEARNER_* service variables in the environment.
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: actor
          image: stride:latest
          imagePullPolicy: IfNotPresent
          # The actor's name in `stride status` defaults to its host name (the pod name).
          args: ["actor", "--learner", "http://stride-learner:50051", "--envs", "8"]
          env:
            - name: STRIDE_TOKEN
              valueFrom:
                secretKeyRef:
                  name: stride-token
                  key: token
          # 8 envs keep about one core busy (~39k env steps/s per core; inference is cheap),
          # about 35 MiB resident. No CPU limit, so stepping is never throttled.
          resources:
            requests:
              cpu: "1"
              memory: 128Mi
            limits:
              memory: 256Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
