apiVersion: v1
kind: Service
metadata:
  name: motionsplice
  labels:
    app.kubernetes.io/name: motionsplice
spec:
  selector:
    app.kubernetes.io/name: motionsplice
  ports:
    - name: http
      port: 80
      targetPort: http
