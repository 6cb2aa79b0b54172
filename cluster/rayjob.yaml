# KubeRay RayJob: creates a Ray cluster, runs one sweep on it, then deletes it.
# See cluster/README.md.
#
#   kubectl apply -f cluster/rayjob.yaml
#   kubectl get rayjob rrt-ray-quick-k -w                       # job / deployment status
#   kubectl logs -f -l job-name=rrt-ray-quick-k                 # the submitter: `ray job submit` + its logs
#   kubectl delete -f cluster/rayjob.yaml
#
# Needs the KubeRay operator, v1.5.1 or newer for spec.rayClusterSpec.authOptions.
# The image is a placeholder: an image FROM rayproject/ray (Ray 2.61, Python 3.11)
# with torch==2.13.0 (CPU build) and this repository installed at /home/ray/rrt-ray
# (see cluster/README.md). The Ray version in the image must match rayVersion.
#
# Checked offline by tests/integration/test_cluster_configs.py against
# cluster/schema/rayjob.schema.json (a hand-written subset of KubeRay's CRD).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: rrt-ray-quick-k
  labels:
    app.kubernetes.io/name: rrt-ray
spec:
  entrypoint: rrt-ray sweep configs/sweeps/quick_k.yaml
  # The submitter pod runs the same image: it uploads its copy of the repository as
  # the job's working_dir, so the relative config path above resolves.
  runtimeEnvYAML: |
    working_dir: /home/ray/rrt-ray
    excludes: [".venv", ".git", "results", "**/__pycache__"]
    env_vars:
      RAY_DEDUP_LOGS: "0"
      PYTHONUNBUFFERED: "1"
  # KubeRay starts a Kubernetes Job that runs `ray job submit` and then follows the logs.
  submissionMode: K8sJobMode
  backoffLimit: 0
  activeDeadlineSeconds: 7200
  # Delete the Ray cluster 10 minutes after the job ends (time to fetch results).
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    rayVersion: "2.61.0"
    enableInTreeAutoscaling: false
    # Token authentication: the operator creates a Secret with a random token and sets
    # RAY_AUTH_MODE / RAY_AUTH_TOKEN in every Ray container and in the submitter.
    authOptions:
      mode: token
    headGroupSpec:
      # Reachable only inside the Kubernetes cluster (the operator and the submitter
      # need it); no Ingress, no LoadBalancer. From a laptop:
      #   kubectl port-forward svc/$(kubectl get rayjob rrt-ray-quick-k \
      #       -o jsonpath='{.status.rayClusterName}')-head-svc 8265:8265
      serviceType: ClusterIP
      enableIngress: false
      rayStartParams:
        # The pod's own network, not the Internet: the submitter pod and the operator
        # talk to the job server through the ClusterIP service.
        dashboard-host: "0.0.0.0"
        # The head runs the sweep's driver only; trials go to the workers.
        num-cpus: "0"
        disable-usage-stats: "true"
      template:
        spec:
          containers:
            - name: ray-head
              image: ghcr.io/REPLACE-ME/rrt-ray:0.1.0
              imagePullPolicy: IfNotPresent
              ports:
                - containerPort: 6379
                  name: gcs-server
                - containerPort: 8265
                  name: dashboard
                - containerPort: 10001
                  name: client
              resources:
                requests:
                  cpu: "2"
                  memory: 4Gi
                limits:
                  cpu: "2"
                  memory: 4Gi
    workerGroupSpecs:
      - groupName: cpu
        replicas: 2
        minReplicas: 2
        maxReplicas: 2
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: ghcr.io/REPLACE-ME/rrt-ray:0.1.0
                imagePullPolicy: IfNotPresent
                resources:
                  requests:
                    cpu: "4"
                    memory: 8Gi
                  limits:
                    cpu: "4"
                    memory: 8Gi
