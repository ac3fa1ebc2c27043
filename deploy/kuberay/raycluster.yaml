# A long-lived depthswarm RayCluster for KubeRay >= 1.6 (ray.io/v1) running Ray
# 2.61.0, the version pyproject.toml pins. Submit runs to it with deploy/submit.sh
# through a port-forward. tests/test_deploy.py validates it strictly against the
# RayCluster CRDs of KubeRay v1.6.2 and v1.7.0 (tests/fixtures/kuberay/).
#
# The image: docker build -f deploy/Dockerfile -t REGISTRY/depthswarm:0.1.0 . && docker push ...
# The token, once per namespace (the same token for every Ray container and for
# your `ray job submit`):
#   kubectl create secret generic depthswarm-ray-auth \
#     --from-literal=auth_token="$(openssl rand -hex 32)"
# spec.authOptions names that Secret: the operator sets RAY_AUTH_MODE=token and
# RAY_AUTH_TOKEN from it in every Ray container, in the autoscaler sidecar should
# enableInTreeAutoscaling be turned on, and in the wait-gcs-ready init containers,
# and uses it itself. (A token set only as container env would leave the operator
# and the autoscaler without it.) Drop secretName to let the operator generate a
# token in a Secret named after the cluster (depthswarm).
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: depthswarm
  labels:
    app.kubernetes.io/name: depthswarm
spec:
  rayVersion: "2.61.0"
  enableInTreeAutoscaling: false
  authOptions:
    mode: token
    secretName: depthswarm-ray-auth
  headGroupSpec:
    # Reachable inside the Kubernetes cluster only; from a laptop use
    # `kubectl port-forward svc/depthswarm-head-svc 8265:8265`.
    serviceType: ClusterIP
    enableIngress: false
    rayStartParams:
      # The pod IP, so the head Service (and KubeRay's RayJob submitter) can reach
      # the dashboard; the ClusterIP Service and the token keep it private.
      dashboard-host: "0.0.0.0"
      disable-usage-stats: "true"
      # No CPUs for Ray tasks on the head: the rollout actors and validation
      # tasks land on the rollout workers. The learner (the job's driver) is an
      # ordinary process of this pod and has the pod's CPU request to itself.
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
          # Ray's object store lives in /dev/shm; the container default is 64 MiB.
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 2Gi
          # Run directories (metrics, checkpoints). Swap for a PersistentVolumeClaim
          # to keep them past the pod.
          - name: runs
            emptyDir: {}
  workerGroupSpecs:
    - groupName: rollout
      replicas: 2
      minReplicas: 1
      maxReplicas: 8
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
                # Each rollout actor renders on the CPU (Mesa llvmpipe): CPUs are
                # what a worker pod is for. KubeRay sets --num-cpus from the limit.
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
