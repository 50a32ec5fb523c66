apiVersion: apps/v1
kind: Deployment
metadata:
  name: motionsplice
  labels:
    app.kubernetes.io/name: motionsplice
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: motionsplice
  template:
    metadata:
      labels:
        app.kubernetes.io/name: motionsplice
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: "/metrics"
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 30
      # The Service named motionsplice would inject MOTIONSPLICE_PORT=tcp://...: not a setting.
      enableServiceLinks: false
      containers:
        - name: motionsplice
          image: motionsplice:latest
          imagePullPolicy: IfNotPresent
          args: ["--workers", "2"]
          ports:
            - name: http
              containerPort: 8000
          envFrom:
            - configMapRef:
                name: motionsplice-config
          env:
            - name: MOTIONSPLICE_ID_SECRET
              valueFrom:
                secretKeyRef:
                  name: motionsplice-secrets
                  key: id-secret
            - name: MOTIONSPLICE_API_KEY
              valueFrom:
                secretKeyRef:
                  name: motionsplice-secrets
                  key: api-key
                  optional: true
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            initialDelaySeconds: 2
            periodSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: "500m"
              memory: "1Gi"
            limits:
              cpu: "2"
              memory: "2Gi"  # 2 workers at MOTIONSPLICE_MAX_STREAMS=42 each: see configmap.yaml
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
