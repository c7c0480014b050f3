# The single-process steps (k-means, training): apply once job/rhp-shards is complete (see
# k8s-indexed-job.yaml). For a GPU, add `nvidia.com/gpu: 1` to the limits and
# TRAIN_ARGS="--device cuda" to env.
apiVersion: batch/v1
kind: Job
metadata:
  name: rhp-finish
spec:
  backoffLimit: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: finish
          image: registry.example.invalid/rhp:latest
          workingDir: /opt/rhp
          command: ["pipelines/cluster/finish.sh"]
          env:
            - { name: STORE, value: /data/store }
            - { name: BIN, value: /opt/rhp/bin }
          resources:
            requests: { cpu: "16", memory: 32Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: rhp-data }
