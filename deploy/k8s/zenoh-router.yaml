# The Zenoh router every crosswalk process connects to as a client. One replica: several
# routers would need to be told about each other (a mesh), which this deployment does
# not configure.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenoh-router
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: zenoh-router
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: zenoh-router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: zenoh-router
    spec:
      automountServiceAccountToken: false
      securityContext:
        # zenohd writes no file with this configuration (no storage plugin); the official
        # image would run it as root otherwise.
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: zenohd
          image: eclipse/zenoh:1.10.2
          # The image's entrypoint runs zenohd with these arguments.
          args: ["-c", "/etc/zenoh/router.json5"]
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
          env:
            - name: RUST_LOG
              value: info
          readinessProbe:
            tcpSocket:
              port: 7447
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: 7447
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: 250m
              memory: 64Mi
            limits:
              cpu: "2"
              memory: 256Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/zenoh
              readOnly: true
            # Only the dictionary: `transport.auth.usrpwd.dictionary_file`.
            - name: users
              mountPath: /run/secrets
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: zenoh-router-config
            items:
              - key: router.json5
                path: router.json5
        - name: users
          secret:
            secretName: crosswalk-zenoh
            defaultMode: 0440
            items:
              - key: zenoh-users
                path: zenoh-users
---
apiVersion: v1
kind: Service
metadata:
  name: zenoh-router
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: zenoh-router
spec:
  selector:
    app.kubernetes.io/name: zenoh-router
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
