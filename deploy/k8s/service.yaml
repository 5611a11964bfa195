apiVersion: v1
kind: Service
metadata:
  name: graspd
  labels:
    app.kubernetes.io/name: graspd
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: graspd
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
    # appProtocol lets meshes and gateways treat this port as HTTP/2 gRPC.
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
---
# For gRPC clients that balance themselves (docs/fleet.md). A ClusterIP
# Service balances TCP connections, and a gRPC client keeps one HTTP/2
# connection, so all its calls land on one pod. Without a cluster IP the DNS
# name resolves to every ready pod's address; a client with round_robin
# (target dns:///graspd-grpc.NAMESPACE.svc.cluster.local:50051) connects to each
# and spreads its calls. Pods that are not ready (draining after SIGTERM,
# warming up) drop out of the answer.
apiVersion: v1
kind: Service
metadata:
  name: graspd-grpc
  labels:
    app.kubernetes.io/name: graspd
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: graspd
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
