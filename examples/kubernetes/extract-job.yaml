# One shard of the images per pod: an indexed Job gives each pod its index
# in JOB_COMPLETION_INDEX, and `--shard auto/3` takes the count from here.
# /data is a volume every pod mounts (images/ and work/ on it); the image
# is one you build with rdd-colmap on its PATH. Then run merge-job.yaml
# (features), match-job.yaml and merge-job.yaml again (final), as
# examples/slurm/submit.sh does with job dependencies.
apiVersion: batch/v1
kind: Job
metadata:
  name: rdd-extract
spec:
  completionMode: Indexed
  completions: 3
  parallelism: 3
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: extract
          image: rdd-colmap:latest
          command: ["/bin/sh", "-c"]
          args:
            - >-
              rdd-colmap --threads 2 extract --quiet --shard auto/3
              --database /data/work/extract_${JOB_COMPLETION_INDEX}.db
              --image-path /data/images
          resources:
            requests: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: rdd-colmap-data}
