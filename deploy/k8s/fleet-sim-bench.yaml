# The load test as a Job: the same bench as deploy/compose/docker-compose.yml, 200
# vehicles at 50 Hz for 60 s, half `a-...` (controller-a), half `b-...` (controller-b).
# The report (JSON) is the pod's stdout: `kubectl -n crosswalk logs job/fleet-sim-bench`.
# The Job's status is the bench's exit code; it is not retried (a second run would not
# measure the same thing).
apiVersion: batch/v1
kind: Job
metadata:
  name: fleet-sim-bench
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: fleet-sim
spec:
  backoffLimit: 0
  activeDeadlineSeconds: 600
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fleet-sim
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # Start only once both shards are ready: the bench drives both, and waits for only
      # the first controller to appear. `sh -c 'until "$0" "$@"; ...' CMD ARGS...` retries
      # the controller's own `healthcheck` (the image has no curl) until it succeeds.
      initContainers:
        - name: wait-controller-a
          image: crosswalk/controller:0.1.0
          imagePullPolicy: IfNotPresent
          command:
            - sh
            - -c
            - 'until "$0" "$@"; do sleep 2; done'
            - crosswalk-controller
            - healthcheck
            - --url
            - http://controller-a:8080/readyz
          resources:
            requests:
              cpu: 10m
              memory: 16Mi
            limits:
              cpu: 100m
              memory: 64Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
        - name: wait-controller-b
          image: crosswalk/controller:0.1.0
          imagePullPolicy: IfNotPresent
          command:
            - sh
            - -c
            - 'until "$0" "$@"; do sleep 2; done'
            - crosswalk-controller
            - healthcheck
            - --url
            - http://controller-b:8080/readyz
          resources:
            requests:
              cpu: 10m
              memory: 16Mi
            limits:
              cpu: 100m
              memory: 64Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      containers:
        - name: fleet-sim
          image: crosswalk/fleet-sim:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is `crosswalk-fleet-sim`.
          args:
            - bench
            - --vehicles
            - "200"
            - --rate-hz
            - "50"
            - --duration
            - "60"
            - --id-prefix
            - a-
            - --id-prefix
            - b-
            - --json
            - --zenoh-user
            - simulator
            - --zenoh-password-file
            - /run/secrets/zenoh-simulator-password
          env:
            - name: ZENOH_CONFIG
              value: /etc/crosswalk/zenoh.json5
            - name: RUST_LOG
              value: warn
          resources:
            # The simulator costs about as much CPU as the controller it drives.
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
            - name: work
              mountPath: /var/lib/crosswalk
            - name: zenoh-config
              mountPath: /etc/crosswalk
              readOnly: true
            - name: zenoh-password
              mountPath: /run/secrets
              readOnly: true
      volumes:
        - name: work
          emptyDir: {}
        - name: zenoh-config
          configMap:
            name: zenoh-client-config
            items:
              - key: zenoh.json5
                path: zenoh.json5
        - name: zenoh-password
          secret:
            secretName: crosswalk-zenoh
            defaultMode: 0440
            items:
              - key: zenoh-simulator-password
                path: zenoh-simulator-password
