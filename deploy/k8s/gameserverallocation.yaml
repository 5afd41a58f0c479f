# Asks the fleet (fleet.yaml) for a game server with room for two dome sessions and their
# visitors, and hands it the sessions: the server reads the annotation `mrdome.dev/sessions`
# once it is Allocated and serves what it names, beside any sessions it hosts already.
#
#   kubectl create -f deploy/k8s/gameserverallocation.yaml -o yaml
#
# The answer's `status` says where the sessions are: `state: Allocated`, the node's `address`
# and the `ports` entry named `http`, e.g. http://ADDRESS:PORT/?session=north-dome&token=...
# (`state: UnAllocated`: no server had room; the autoscaler's buffer is being refilled, ask
# again). Each allocation is a request made once: create it again for the next pair of domes.
apiVersion: allocation.agones.dev/v1
kind: GameServerAllocation
spec:
  # Tried in order. First a server that is serving already and has room: two free places in
  # its `sessions` list and four in its `users` counter (the visitors expected). Only then a
  # fresh Ready one, so that busy servers fill up before idle ones are taken.
  selectors:
    - matchLabels:
        agones.dev/fleet: mrdome
      gameServerState: Allocated
      lists:
        sessions:
          minAvailable: 2
      counters:
        users:
          minAvailable: 4
    - matchLabels:
        agones.dev/fleet: mrdome
      gameServerState: Ready
  # Among the servers a selector matches, prefer the fullest (least room left): Packed puts
  # allocations on the busiest nodes, and these break ties on a node.
  scheduling: Packed
  priorities:
    - type: List
      key: sessions
      order: Ascending
    - type: Counter
      key: users
      order: Ascending
  # The two sessions' places in the list are taken at allocation, in the same step as the
  # match, so that a second allocation made before the server has loaded these sessions cannot
  # count on the same places. (The server keeps the list at the sessions it serves from then
  # on; the `users` counter it keeps at the users connected, so it gets no action here.)
  lists:
    sessions:
      addValues: ["north-dome", "south-dome"]
  metadata:
    annotations:
      # The sessions to host: a JSON array of objects with the keys of a `[[sessions]]` table
      # of deploy/mrdome.toml. Scenes are files in the image, relative to /opt/mrdome. Put real
      # tokens here: anyone who reads this allocation can join with them.
      mrdome.dev/sessions: |
        [
          {
            "name": "north-dome",
            "scene": "scenes/bunny-table.json",
            "scenes": ["scenes/fire.json"],
            "token": "change-me-north-visitors",
            "operator_token": "change-me-north-operator",
            "display_token": "change-me-north-display"
          },
          {
            "name": "south-dome",
            "scene": "scenes/surround.json",
            "token": "change-me-south-visitors",
            "operator_token": "change-me-south-operator",
            "display_token": "change-me-south-display",
            "dome": { "size": 2048, "fov_degrees": 210, "fps": 10 }
          }
        ]
