# A fleet of mrdome game servers, one GPU each. Agones keeps `replicas` of them (the
# FleetAutoscaler, fleetautoscaler.yaml, moves that number); each starts Ready once its render
# device and scenes are up, is Allocated by a GameServerAllocation (gameserverallocation.yaml)
# that names the sessions it hosts, and shuts down after its last visitor has been gone for
# `[agones] idle_shutdown_s`, when the fleet makes a fresh one in its place.
#
#   kubectl apply -f deploy/k8s/mrdome-config.yaml -f deploy/k8s/fleet.yaml
#
# Set the image to the one you pushed (deploy/k8s/Containerfile, target `gpu`).
#
# On nodes without a GPU (to try the fleet out): the `cpu` image target, no `nvidia.com/gpu`
# limit and no toleration, and CPU for lavapipe to render with instead, e.g.
#   resources: { requests: { cpu: "4", memory: 2Gi }, limits: { memory: 4Gi } }
# and `max_users` in the ConfigMap (with the `users` counter's capacity below) lowered to what
# the node's cores render: a few users, not sixteen.
apiVersion: agones.dev/v1
kind: Fleet
metadata:
  name: mrdome
  labels:
    app.kubernetes.io/name: mrdome
spec:
  replicas: 2
  # Allocate onto the nodes already busiest, so that the autoscaler can empty and remove others.
  scheduling: Packed
  strategy:
    type: RollingUpdate
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mrdome
    spec:
      container: mrdome
      ports:
        # One port for everything: HTTP (the pages, the operator API, /healthz, /readyz,
        # /metrics), the WebSocket at /ws and the MJPEG dome streams. Agones picks a free port of
        # the node (Dynamic) and maps it to 8080; the allocation's status says which.
        - name: http
          portPolicy: Dynamic
          containerPort: 8080
          protocol: TCP
      health:
        # The server pings every `[agones] health_every_s` (2 s) from its render loop, so a
        # wedged renderer stops them: three periods of 5 s without a ping make it Unhealthy and
        # Agones replaces it. The first check waits for the device and the scenes (lavapipe and
        # a scene's precomputed light transfer take a while on a cold node).
        disabled: false
        initialDelaySeconds: 30
        periodSeconds: 5
        failureThreshold: 3
      # What allocation packs by. The server keeps both current: `users` counts the users
      # connected (capacity: `max_users`), `sessions` holds the names of the sessions it hosts
      # (capacity: `[agones] max_sessions`). Both capacities are the ConfigMap's.
      counters:
        users:
          count: 0
          capacity: 16
      lists:
        sessions:
          capacity: 8
          values: []
      # A game server in use is not evicted for a node's upgrade or the cluster autoscaler.
      eviction:
        safe: Never
      template:
        metadata:
          labels:
            app.kubernetes.io/name: mrdome
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            fsGroup: 10001
            seccompProfile:
              type: RuntimeDefault
          # Longer than the server's drain (`shutdown_grace_s`, 5 s) with room to spare.
          terminationGracePeriodSeconds: 30
          containers:
            - name: mrdome
              image: REGISTRY/mrdome:gpu
              args:
                - serve
                - --config
                - /etc/mrdome/mrdome.toml
                - --supervisor
                - agones
                - --gpus
                - all
              ports:
                - name: http
                  containerPort: 8080
                  protocol: TCP
              resources:
                requests:
                  cpu: "2"
                  memory: 2Gi
                # Quantities are strings here: the Fleet's schema (its CRD's) takes no number.
                limits:
                  memory: 6Gi
                  nvidia.com/gpu: "1"
              securityContext:
                allowPrivilegeEscalation: false
                capabilities:
                  drop: ["ALL"]
              volumeMounts:
                - name: config
                  mountPath: /etc/mrdome
                  readOnly: true
                - name: data
                  mountPath: /var/lib/mrdome
          volumes:
            - name: config
              configMap:
                name: mrdome-config
            # The store of the sessions' shared state: lives as long as the pod does.
            - name: data
              emptyDir:
                sizeLimit: 1Gi
          # GPU node pools are commonly tainted so that only pods asking for a GPU land there.
          tolerations:
            - key: nvidia.com/gpu
              operator: Exists
              effect: NoSchedule
