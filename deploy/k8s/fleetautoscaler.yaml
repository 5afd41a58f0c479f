# Keeps the fleet (fleet.yaml) a few ready servers ahead of its allocations, so that a dome's
# allocation finds a server whose GPU is up and scenes are loaded instead of waiting for a pod
# to be scheduled and start (a GPU node the cluster autoscaler has to add takes minutes).
#
#   kubectl apply -f deploy/k8s/fleetautoscaler.yaml
#
# Every `sync.fixedInterval.seconds` Agones sets the fleet's replicas to the allocated game
# servers plus `bufferSize` ready ones, within `minReplicas` and `maxReplicas`.
apiVersion: autoscaling.agones.dev/v1
kind: FleetAutoscaler
metadata:
  name: mrdome
  labels:
    app.kubernetes.io/name: mrdome
spec:
  fleetName: mrdome
  policy:
    type: Buffer
    buffer:
      # Two servers always Ready: two domes can start at once without waiting. A percentage
      # ("20%") scales the buffer with the allocated servers instead.
      bufferSize: 2
      # Never fewer than two servers (the buffer when nothing is allocated), so one GPU node
      # or two stay up while the building is closed.
      minReplicas: 2
      # Never more than twenty: a ceiling on GPUs, and so on cost, whatever the demand.
      maxReplicas: 20
  sync:
    type: FixedInterval
    fixedInterval:
      # How often the buffer is looked at and the replicas set.
      seconds: 30
