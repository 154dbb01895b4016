# The paper's study with 10 million crossings (3,333,334 for each of the three methods)
# in 8 parts: pod K of the Indexed Job `fleet-sim-study` runs part K (`--shards 8` reads
# K from JOB_COMPLETION_INDEX, which Kubernetes sets in each pod of an Indexed Job) and
# writes study-part-K-of-8.json to the shared volume; `fleet-sim-study-merge` waits for
# the eight parts there and writes study.csv, summary.json and the figures beside them,
# byte for byte what one process would have written. Change the size in both Jobs
# (--crossings, --shards and completions); the merge refuses parts of another study.
#
# The volume is read and written by pods on any node: a ReadWriteMany claim (NFS, CephFS,
# a cloud file share). The parts take some 480 bytes a crossing on it (4.8 GB for 10
# million), the merged study.csv some 125, and each of the two SVG figures, which draw
# every crossing, some 130 more.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: study-results
  namespace: crosswalk
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 20Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: fleet-sim-study
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: fleet-sim-study
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  # A part is deterministic, so a retried pod writes the same file.
  backoffLimit: 8
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fleet-sim-study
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
      containers:
        - name: part
          image: crosswalk/fleet-sim:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is `crosswalk-fleet-sim`.
          args:
            - study
            - --crossings
            - "3333334"
            - --seed
            - "1"
            - --state
            - CA
            - --shards
            - "8"
            - --out
            - /var/lib/crosswalk/results/parts
            - --json
          resources:
            # A part keeps its crossings in memory until it writes them: some 410 bytes
            # a crossing, 0.5 GB for its 1.25 million.
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: results
              mountPath: /var/lib/crosswalk/results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: study-results
---
apiVersion: batch/v1
kind: Job
metadata:
  name: fleet-sim-study-merge
  namespace: crosswalk
  labels:
    app.kubernetes.io/name: fleet-sim-study-merge
spec:
  backoffLimit: 2
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fleet-sim-study-merge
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
      containers:
        - name: merge
          image: crosswalk/fleet-sim:0.1.0
          imagePullPolicy: IfNotPresent
          # Started with the parts: it waits (a file at a time appears whole, renamed
          # into place) until all eight are there, then merges.
          args:
            - merge
            - --parts
            - /var/lib/crosswalk/results/parts
            - --out
            - /var/lib/crosswalk/results/study
            - --wait-s
            - "86400"
            - --json
          resources:
            # The merge holds every crossing: some 710 bytes each, 7 GB for 10 million.
            requests:
              cpu: 100m
              memory: 8Gi
            limits:
              cpu: "1"
              memory: 10Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: results
              mountPath: /var/lib/crosswalk/results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: study-results
