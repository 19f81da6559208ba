# demcal workers as a Kubernetes Job: N pods, each one `demcal worker`, serving the studies
# queued in a shared PostgreSQL database. UNTESTED: no Kubernetes cluster was available;
# the same worker runs under SLURM in deploy/slurm/test-local.sh.
#
# The image must hold the demcal binary (built with `cargo build --release`). The database
# URL comes from a Secret:
#   kubectl create secret generic demcal-db \
#     --from-literal=url='postgres://demcal:PASSWORD@dbhost/studies'
# Start the study's orchestrator anywhere that reaches the database:
#   demcal calibrate --target targets/steel.json --db "$URL" --workers 0
apiVersion: batch/v1
kind: Job
metadata:
  name: demcal-workers
spec:
  parallelism: 8            # workers at once
  completions: 8
  backoffLimit: 16          # a pod that dies loses only its trial (the lease runs out)
  template:
    spec:
      restartPolicy: OnFailure
      # SIGTERM on eviction or deletion: the worker gives its running trial back to the
      # queue; give it time to say so.
      terminationGracePeriodSeconds: 30
      containers:
        - name: worker
          image: demcal:latest   # an image of your own with the demcal binary
          command: ["demcal", "worker", "--threads", "2", "--lease", "120", "--idle-exit", "600"]
          env:
            - name: DEMCAL_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: demcal-db
                  key: url
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 2Gi
