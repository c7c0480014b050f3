# Kubernetes: an Indexed Job of N shards over a ReadWriteMany volume, then (k8s-finish-job.yaml)
# a Job for the single-process steps:
#   kubectl apply -f pipelines/cluster/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/rhp-shards
#   kubectl apply -f pipelines/cluster/k8s-finish-job.yaml
# The image holds the repository's pipelines/ and the release binaries in /opt/rhp/bin
# (e.g. `cargo build --release --workspace --bins` in a Dockerfile); the volume `rhp-data`
# holds raw/ and store/. JOB_COMPLETION_INDEX is 0-based; shards are 1-based. Keep the shard
# count in `args` equal to `completions`.
apiVersion: batch/v1
kind: Job
metadata:
  name: rhp-shards
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.invalid/rhp:latest
          workingDir: /opt/rhp
          command: ["bash", "-c"]
          args:
            - pipelines/cluster/shard.sh "$((JOB_COMPLETION_INDEX + 1))" 16
          env:
            - { name: STORE, value: /data/store }
            - { name: RAW, value: /data/raw }
            - { name: BIN, value: /opt/rhp/bin }
            - { name: THREADS, value: "4" }
          resources:
            requests: { cpu: "4", memory: 8Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: rhp-data }
