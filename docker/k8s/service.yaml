# Load-balances the grasp service's replicas inside the cluster on port 80.
apiVersion: v1
kind: Service
metadata:
  name: cffgn-grasp
  labels:
    app.kubernetes.io/name: cffgn-grasp
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: cffgn-grasp
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
