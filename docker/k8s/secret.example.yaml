# Example only: create the real secret out of band (kubectl create secret generic ...).
apiVersion: v1
kind: Secret
metadata:
  name: motionsplice-secrets
type: Opaque
stringData:
  id-secret: "replace-with-a-long-random-string"
  api-key: ""
