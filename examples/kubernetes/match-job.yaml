# One shard of the pairs per pod, reading /data/work/features.db (the merge
# of the extract shards) and writing its own matches_K.db.
apiVersion: batch/v1
kind: Job
metadata:
  name: rdd-match
spec:
  completionMode: Indexed
  completions: 3
  parallelism: 3
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: match
          image: rdd-colmap:latest
          command: ["/bin/sh", "-c"]
          args:
            - >-
              rdd-colmap --threads 2 match --quiet --shard auto/3
              --database /data/work/features.db
              --output /data/work/matches_${JOB_COMPLETION_INDEX}.db
          resources:
            requests: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: rdd-colmap-data}
