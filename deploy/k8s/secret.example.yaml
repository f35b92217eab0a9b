# The shared token as a Secret (key `token`), read by the learner and the actors as
# STRIDE_TOKEN. Not listed in kustomization.yaml, so `kubectl apply -k` never overwrites a
# real token with this placeholder. Create the real one instead with
#   kubectl create secret generic stride-token --from-literal=token=$(openssl rand -hex 16)
# or copy this file, put a random value in it, and apply that copy (keep it out of git).
apiVersion: v1
kind: Secret
metadata:
  name: stride-token
  labels:
    app.kubernetes.io/name: stride
type: Opaque
stringData:
  token: replace-with-a-random-secret
