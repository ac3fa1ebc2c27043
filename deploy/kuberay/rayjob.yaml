# One depthswarm training run as a KubeRay RayJob (ray.io/v1): KubeRay creates a
# RayCluster, submits the entrypoint, and deletes the cluster when it finishes.
#
# For KubeRay >= 1.6 and Ray 2.61.0, the version pyproject.toml pins;
# tests/test_deploy.py validates it strictly against the RayJob CRDs of KubeRay
# v1.6.2 and v1.7.0 (tests/fixtures/kuberay/).
#
# Token auth here uses spec.rayClusterSpec.authOptions: the operator creates a
# Kubernetes Secret holding a random token, named after the RayCluster it
# creates, sets RAY_AUTH_MODE / RAY_AUTH_TOKEN from it in every Ray container, in
# the autoscaler sidecar (if enabled) and in the submitter, and sends it when it
# polls the job's status. (A token set only through container env would lock the
# operator's own status polling out.) Read it while the cluster runs:
#   kubectl get secret "$(kubectl get rayjob depthswarm-train \
#     -o jsonpath='{.status.rayClusterName}')" -o jsonpath='{.data.auth_token}' | base64 -d
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: depthswarm-train
  labels:
    app.kubernetes.io/name: depthswarm
spec:
  entrypoint: >-
    python -m learner.main --address auto --actors 8
    --run-dir /home/depthswarm/runs/rayjob --total-steps 20000000
  runtimeEnvYAML: |
    env_vars:
      MUJOCO_GL: egl
      PYOPENGL_PLATFORM: egl
      LP_NUM_THREADS: "1"
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  activeDeadlineSeconds: 86400
  rayClusterSpec:
    rayVersion: "2.61.0"
    enableInTreeAutoscaling: false
    authOptions:
      mode: token
    headGroupSpec:
      serviceType: ClusterIP
      enableIngress: false
      rayStartParams:
        # The pod IP, so the submitter reaches the dashboard through the
        # ClusterIP head Service; the token protects it.
        dashboard-host: "0.0.0.0"
        disable-usage-stats: "true"
        # No CPUs for Ray tasks on the head: the rollout actors and validation
        # tasks land on the rollout workers; the learner (the entrypoint, run by
        # the job's supervisor) has the pod's CPU request to itself.
        num-cpus: "0"
      template:
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 1000
            runAsGroup: 1000
            fsGroup: 1000
          containers:
            - name: ray-head
              image: registry.example.com/depthswarm:0.1.0
              imagePullPolicy: IfNotPresent
              env:
                - name: MUJOCO_GL
                  value: egl
                - name: PYOPENGL_PLATFORM
                  value: egl
                - name: LP_NUM_THREADS
                  value: "1"
              ports:
                - containerPort: 6379
                  name: gcs-server
                - containerPort: 8265
                  name: dashboard
                - containerPort: 10001
                  name: client
              resources:
                requests:
                  cpu: "4"
                  memory: 8Gi
                limits:
                  cpu: "4"
                  memory: 8Gi
              securityContext:
                allowPrivilegeEscalation: false
                capabilities:
                  drop: ["ALL"]
              volumeMounts:
                - name: dshm
                  mountPath: /dev/shm
                - name: runs
                  mountPath: /home/depthswarm/runs
          volumes:
            - name: dshm
              emptyDir:
                medium: Memory
                sizeLimit: 2Gi
            # The run directory dies with the cluster: use a PersistentVolumeClaim
            # to keep checkpoints and metrics.
            - name: runs
              emptyDir: {}
    workerGroupSpecs:
      - groupName: rollout
        replicas: 2
        minReplicas: 2
        maxReplicas: 2
        rayStartParams:
          disable-usage-stats: "true"
        template:
          spec:
            securityContext:
              runAsNonRoot: true
              runAsUser: 1000
              runAsGroup: 1000
              fsGroup: 1000
            containers:
              - name: ray-worker
                image: registry.example.com/depthswarm:0.1.0
                imagePullPolicy: IfNotPresent
                env:
                  - name: MUJOCO_GL
                    value: egl
                  - name: PYOPENGL_PLATFORM
                    value: egl
                  - name: LP_NUM_THREADS
                    value: "1"
                resources:
                  requests:
                    cpu: "8"
                    memory: 16Gi
                  limits:
                    cpu: "8"
                    memory: 16Gi
                securityContext:
                  allowPrivilegeEscalation: false
                  capabilities:
                    drop: ["ALL"]
                volumeMounts:
                  - name: dshm
                    mountPath: /dev/shm
            volumes:
              - name: dshm
                emptyDir:
                  medium: Memory
                  sizeLimit: 4Gi
