# `mrdome load` from many pods, beside the Agones fleet that serves mrdome: the agents as an
# indexed Job behind a headless Service, and a coordinator Job that splits the scenario across
# them and merges their histograms. Apply it in the fleet's namespace:
#
#   kubectl create configmap load-scenario --from-file=scenario.json=deploy/load-scenarios.json
#   kubectl apply -f deploy/k8s/load.yaml
#   kubectl logs job/load-coordinator -f
#
# Set the image to the one the fleet runs, and MRDOME_URL to the game server to load (the
# address an allocation returns, or a Service in front of the fleet). The coordinator keeps
# trying each agent for a minute, so the two Jobs may start in any order. Each agent serves one
# run (`--once`) and exits, and so does the coordinator: the Jobs complete, and a broken
# threshold fails the coordinator's Job.
apiVersion: v1
kind: Service
metadata:
  name: load-agents
spec:
  clusterIP: None          # headless: each agent pod is load-agent-N.load-agents
  selector:
    job-name: load-agent
  ports:
    - name: agent
      port: 7070
---
apiVersion: batch/v1
kind: Job
metadata:
  name: load-agent
spec:
  completionMode: Indexed   # pods are named load-agent-0, load-agent-1, ...
  completions: 2
  parallelism: 2
  backoffLimit: 0
  template:
    spec:
      subdomain: load-agents
      restartPolicy: Never
      containers:
        - name: agent
          image: mrdome:latest
          args: ["load", "--agent", "--listen", "0.0.0.0:7070", "--once"]
          ports:
            - containerPort: 7070
          resources:
            requests: { cpu: "2", memory: 1Gi }
---
apiVersion: batch/v1
kind: Job
metadata:
  name: load-coordinator
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: coordinator
          image: mrdome:latest
          env:
            - name: MRDOME_URL
              value: ws://mrdome.default.svc.cluster.local:8080/ws
          command: ["sh", "-c"]
          args:
            - >-
              mrdome load --url "$MRDOME_URL"
              --agents load-agent-0.load-agents:7070,load-agent-1.load-agents:7070
              --script /scenario/scenario.json --html /reports/report.html
          volumeMounts:
            - { name: scenario, mountPath: /scenario }
            - { name: reports, mountPath: /reports }
      volumes:
        - name: scenario
          configMap: { name: load-scenario }
        - name: reports
          emptyDir: {}       # a PersistentVolumeClaim keeps the report after the pod
