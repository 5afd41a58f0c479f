# The configuration every game server of the fleet (fleet.yaml) starts with, mounted at
# /etc/mrdome/mrdome.toml. deploy/mrdome.toml documents every key; this file sets only what a
# pod needs to differ from the defaults.
#
#   kubectl apply -f deploy/k8s/mrdome-config.yaml
#
# It lists no dome session: a fleet's servers are interchangeable until one is allocated, and
# the sessions a server hosts come with its allocation (the GameServerAllocation's annotation
# `mrdome.dev/sessions`, gameserverallocation.yaml). Until then a server serves /healthz,
# /readyz and /metrics, and nothing anyone can join. (A session listed here would be on every
# server, counted against `max_sessions`, and open to whoever finds a ready server's port.)
#
# The capacities the fleet publishes to Agones must be these: the `users` counter's capacity is
# `max_users` and the `sessions` list's is `[agones] max_sessions` (tests/manifests.rs holds the
# fleet to it).
apiVersion: v1
kind: ConfigMap
metadata:
  name: mrdome-config
  labels:
    app.kubernetes.io/name: mrdome
data:
  mrdome.toml: |
    # Every interface of the pod: the fleet's port policy maps a node port to 8080.
    listen = "0.0.0.0:8080"
    # Relative to the image's working directory, /opt/mrdome, where the scenes are.
    scene = "scenes/demo-dome.json"
    # The pod's volume (fleet.yaml): it outlives a restart of the container but not the pod,
    # which lives as long as the game server does.
    data = "/var/lib/mrdome"
    # Users of all of a server's sessions together, on its one GPU.
    max_users = 16
    # No fixed sessions: each comes with an allocation (written out, or the default `demo`
    # session would be served).
    sessions = []

    [agones]
    # Seconds between health pings from the render loop; the fleet's `health.periodSeconds`
    # must leave room for a few.
    health_every_s = 2.0
    # An allocated server with no user for this long drains and shuts down; the fleet then
    # makes a fresh one in its place.
    idle_shutdown_s = 60.0
    # Sessions one server hosts at once: the `sessions` list's capacity.
    max_sessions = 8

