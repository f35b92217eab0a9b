# The learner's stable address inside the cluster: actors dial http://stride-learner:50051.
apiVersion: v1
kind: Service
metadata:
  name: stride-learner
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: learner
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      # Plain (cleartext) HTTP/2, as the learner speaks without --tls-cert.
      appProtocol: kubernetes.io/h2c
