"""grpcio (the reference gRPC stack) against a TLS + mTLS + token graspd.

Run by tests/server_security.rs with: ADDR CA CERT KEY DETECT_TOKEN ADMIN_TOKEN.
Messages are hand-encoded protobuf bytes (no generated stubs needed): an empty
message is b"", DeleteCameraRequest{id} is field 1 as a string, and
HealthCheckResponse{status: SERVING} is b"\\x08\\x01". Prints one line per check
and exits non-zero on the first surprise.
"""
import sys

import grpc

addr, ca, cert, key, detect, admin = sys.argv[1:7]
read = lambda p: open(p, "rb").read()
ident = lambda b: b
opts = [("grpc.ssl_target_name_override", "localhost")]


def channel(with_cert):
    creds = grpc.ssl_channel_credentials(
        root_certificates=read(ca),
        private_key=read(key) if with_cert else None,
        certificate_chain=read(cert) if with_cert else None,
    )
    return grpc.secure_channel(addr, creds, options=opts)


def call(ch, method, body=b"", token=None):
    fn = ch.unary_unary(method, request_serializer=ident, response_deserializer=ident)
    md = [("authorization", "Bearer " + token)] if token else None
    try:
        return grpc.StatusCode.OK, fn(body, metadata=md, timeout=30)
    except grpc.RpcError as e:
        return e.code(), e.details()


def expect(what, got, code):
    print(f"{what}: {got[0].name}")
    if got[0] != code:
        print(f"FAIL {what}: expected {code.name}, got {got}", file=sys.stderr)
        sys.exit(1)
    return got[1]


ch = channel(True)
body = expect("health without a token", call(ch, "/grpc.health.v1.Health/Check"), grpc.StatusCode.OK)
assert body == b"\x08\x01", body
M = "/graspd.v1.GraspDetector/"
expect("GetModel without a token", call(ch, M + "GetModel"), grpc.StatusCode.UNAUTHENTICATED)
expect("GetModel, wrong token", call(ch, M + "GetModel", token="nope"), grpc.StatusCode.UNAUTHENTICATED)
small = expect("GetModel, detect token", call(ch, M + "GetModel", token=detect), grpc.StatusCode.OK)
full = expect("GetModel, admin token", call(ch, M + "GetModel", token=admin), grpc.StatusCode.OK)
assert len(full) > len(small) > 0, (small, full)
delete = b"\x0a\x07missing"
expect("DeleteCamera, detect token", call(ch, M + "DeleteCamera", delete, detect), grpc.StatusCode.PERMISSION_DENIED)
expect("DeleteCamera, admin token", call(ch, M + "DeleteCamera", delete, admin), grpc.StatusCode.NOT_FOUND)
expect("no client certificate", call(channel(False), "/grpc.health.v1.Health/Check"), grpc.StatusCode.UNAVAILABLE)
print("grpcio: all checks passed")
