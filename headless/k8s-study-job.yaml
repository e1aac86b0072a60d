# The full study as a Kubernetes Indexed Job: each pod runs the trials whose id
# modulo the completion count is its JOB_COMPLETION_INDEX into its own folder
# on a shared volume; merge afterwards with
#   gazegrasp merge /runs/study/shard-* --out /runs/study/merged
# Build an image with the release binary and the repository (scenes, models,
# assets) at /gazegrasp and Mesa's Vulkan drivers (mesa-vulkan-drivers).
apiVersion: batch/v1
kind: Job
metadata:
  name: gazegrasp-study
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 16
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: study
          image: gazegrasp:latest
          workingDir: /gazegrasp
          env:
            - name: GAZEGRASP_SHARD_COUNT
              value: "8"
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec ./target/release/gazegrasp study
              --scene scenes/paper-table1.toml --trials 15 --seed 1
              --out /runs/study/shard-$JOB_COMPLETION_INDEX
          resources:
            requests: { cpu: "2", memory: 4Gi }
          volumeMounts:
            - { name: runs, mountPath: /runs }
      volumes:
        - name: runs
          persistentVolumeClaim: { claimName: gazegrasp-runs }
