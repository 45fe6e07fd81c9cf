# The merges: with MERGE="features.db extract_*.db" after the extract Job,
# and MERGE="database.db features.db matches_*.db" after the match Job
# (the first word is the output). `merge` refuses a missing or unfinished
# shard, so a Job that ran early fails instead of merging half.
apiVersion: batch/v1
kind: Job
metadata:
  name: rdd-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: rdd-colmap:latest
          env:
            - {name: MERGE, value: "features.db extract_*.db"}
          command: ["/bin/sh", "-c"]
          args:
            - cd /data/work && set -- $MERGE && out=$1 && shift && rdd-colmap merge --quiet --output "$out" "$@"
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: rdd-colmap-data}
