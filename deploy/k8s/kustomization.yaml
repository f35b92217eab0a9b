# kubectl apply -k deploy/k8s
# The token Secret is created beforehand (see secret.example.yaml). Point the image at your
# registry with `kustomize edit set image stride=REGISTRY/stride:TAG` or by editing below;
# add `namespace:` to deploy somewhere other than the current namespace.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - learner-service.yaml
  - learner-statefulset.yaml
  - actor-deployment.yaml
images:
  - name: stride
    newTag: latest
