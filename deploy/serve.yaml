# The Ray Serve engine as a Serve config (docs/deploy.md, "Scaling out with Ray Serve"):
#
#   ray start --head --node-ip-address HEAD_IP          # the head node; workers: ray start --address HEAD_IP:6379
#   serve run deploy/serve.yaml                         # or `serve deploy deploy/serve.yaml` to leave it running
#
# `args` are Settings fields (server/aceslam_server/settings.py) and override ACESLAM_* variables;
# the builder sizes the Localizer deployment from them (autoscaling bounds, CPUs, GPUs when the
# cluster has any). Every node needs the project installed with the server and scale extras.
proxy_location: EveryNode          # an HTTP proxy on every node; put a load balancer in front
http_options:
  host: 0.0.0.0
  port: 8000
applications:
  - name: aceslam
    route_prefix: /
    import_path: aceslam_server.ray_engine:app_builder
    args:
      device: auto                     # cuda on GPU nodes (then ray_replica_gpus per replica)
      ray_min_replicas: 1
      ray_max_replicas: 8
      ray_target_ongoing_requests: 2
      ray_max_maps_per_replica: 32     # a loaded map is ~1 MB; a replica process ~0.5 GB
      ray_replica_cpus: 1
      ray_replica_gpus: 0.25           # 4 Localizer replicas share a GPU
    runtime_env:
      env_vars:
        # shared state every replica reads; SQLite (unset) only works with every replica on one box
        ACESLAM_DATABASE_URL: postgresql://aceslam@db.internal:5432/aceslam
        ACESLAM_DATA_DIR: /var/lib/aceslam   # per node: extractor cache, session signing key
