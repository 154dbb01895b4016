# The two controller shards: controller-a takes the vehicles whose ids start `a-`,
# controller-b those starting `b-` (`--vehicles` is a key-expression chunk; `$*` is not
# expanded by Kubernetes, which expands only `$(VAR)`). Each has its own HTTP Service.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: controller-a
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: controller
    app.kubernetes.io/instance: controller-a
spec:
  # One pod per shard: a second replica with the same --vehicles would answer every
  # perception twice. Recreate, so the old pod is gone before the new one starts.
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: controller
      app.kubernetes.io/instance: controller-a
  template:
    metadata:
      labels:
        app.kubernetes.io/name: controller
        app.kubernetes.io/instance: controller-a
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The Secret's files are group-readable (0440) for this group.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: controller
          image: crosswalk/controller:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is `crosswalk-controller`.
          args:
            - serve
            - --vehicles
            - a-$*
            - --instance-id
            - controller-a
            - --http
            - 0.0.0.0:8080
            - --data-dir
            - /var/lib/crosswalk
            - --log-format
            - json
            - --zenoh-user
            - controller
            - --zenoh-password-file
            - /run/secrets/zenoh-controller-password
            - --fleet-registry
            - /etc/crosswalk/fleet.toml
          env:
            - name: ZENOH_CONFIG
              value: /etc/crosswalk/zenoh.json5
            - name: RUST_LOG
              value: info
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          livenessProbe:
            httpGet:
              path: /healthz
              port: 8080
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz
              port: 8080
            periodSeconds: 5
            failureThreshold: 2
          resources:
            # Sized from the load figures (docs/performance.md): a shard of the bench's
            # fleet takes a small part of the requests. The limits leave room for bursts,
            # for a larger fleet and for the POMDP's table.
            requests:
              cpu: 500m
              memory: 128Mi
            limits:
              cpu: "2"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/crosswalk
            # SQLite may put temporary files here; the root filesystem is read-only.
            - name: tmp
              mountPath: /tmp
            - name: zenoh-config
              mountPath: /etc/crosswalk
              readOnly: true
            - name: zenoh-password
              mountPath: /run/secrets
              readOnly: true
      volumes:
        # The rules, parameters and audit log. An emptyDir keeps them across container
        # restarts but not when the pod is replaced (the instances re-learn the latest
        # rules and parameters from each other's cached configuration topic); for an
        # audit log that outlives the pod, use a PersistentVolumeClaim here.
        - name: data
          emptyDir: {}
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        - name: zenoh-config
          configMap:
            name: zenoh-client-config
            items:
              - key: zenoh.json5
                path: zenoh.json5
              # Whose vehicles a gateway's batches may carry: the registry the
              # router's access control is made from.
              - key: fleet.toml
                path: fleet.toml
        - name: zenoh-password
          secret:
            secretName: crosswalk-zenoh
            defaultMode: 0440
            items:
              - key: zenoh-controller-password
                path: zenoh-controller-password
---
apiVersion: v1
kind: Service
metadata:
  name: controller-a
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: controller
    app.kubernetes.io/instance: controller-a
spec:
  selector:
    app.kubernetes.io/name: controller
    app.kubernetes.io/instance: controller-a
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: controller-b
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: controller
    app.kubernetes.io/instance: controller-b
spec:
  # One pod per shard: a second replica with the same --vehicles would answer every
  # perception twice. Recreate, so the old pod is gone before the new one starts.
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: controller
      app.kubernetes.io/instance: controller-b
  template:
    metadata:
      labels:
        app.kubernetes.io/name: controller
        app.kubernetes.io/instance: controller-b
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The Secret's files are group-readable (0440) for this group.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: controller
          image: crosswalk/controller:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is `crosswalk-controller`.
          args:
            - serve
            - --vehicles
            - b-$*
            - --instance-id
            - controller-b
            - --http
            - 0.0.0.0:8080
            - --data-dir
            - /var/lib/crosswalk
            - --log-format
            - json
            - --zenoh-user
            - controller
            - --zenoh-password-file
            - /run/secrets/zenoh-controller-password
            - --fleet-registry
            - /etc/crosswalk/fleet.toml
          env:
            - name: ZENOH_CONFIG
              value: /etc/crosswalk/zenoh.json5
            - name: RUST_LOG
              value: info
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          livenessProbe:
            httpGet:
              path: /healthz
              port: 8080
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz
              port: 8080
            periodSeconds: 5
            failureThreshold: 2
          resources:
            # Sized from the load figures (docs/performance.md): a shard of the bench's
            # fleet takes a small part of the requests. The limits leave room for bursts,
            # for a larger fleet and for the POMDP's table.
            requests:
              cpu: 500m
              memory: 128Mi
            limits:
              cpu: "2"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/crosswalk
            # SQLite may put temporary files here; the root filesystem is read-only.
            - name: tmp
              mountPath: /tmp
            - name: zenoh-config
              mountPath: /etc/crosswalk
              readOnly: true
            - name: zenoh-password
              mountPath: /run/secrets
              readOnly: true
      volumes:
        # The rules, parameters and audit log. An emptyDir keeps them across container
        # restarts but not when the pod is replaced (the instances re-learn the latest
        # rules and parameters from each other's cached configuration topic); for an
        # audit log that outlives the pod, use a PersistentVolumeClaim here.
        - name: data
          emptyDir: {}
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        - name: zenoh-config
          configMap:
            name: zenoh-client-config
            items:
              - key: zenoh.json5
                path: zenoh.json5
              # Whose vehicles a gateway's batches may carry: the registry the
              # router's access control is made from.
              - key: fleet.toml
                path: fleet.toml
        - name: zenoh-password
          secret:
            secretName: crosswalk-zenoh
            defaultMode: 0440
            items:
              - key: zenoh-controller-password
                path: zenoh-controller-password
---
apiVersion: v1
kind: Service
metadata:
  name: controller-b
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: controller
    app.kubernetes.io/instance: controller-b
spec:
  selector:
    app.kubernetes.io/name: controller
    app.kubernetes.io/instance: controller-b
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
