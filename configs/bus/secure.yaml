# The robot bridge's side of a secure bus: TLS with client certificates (mTLS) and Zenoh's access
# control. Certificates for a first try: `make certs` (scripts/make-test-certs.sh → certs/).
#   teleop robot --hand configs/hands/allegro_right.yaml --bus configs/bus/secure.yaml
# The pipeline's side: configs/bus/secure-pipeline.yaml. Reference: docs/configuration.md#bus.
mode: peer
listen: [tls/127.0.0.1:7448]        # the robot machine's address in a lab
session: lab
tls:
  root_ca_certificate: ../../certs/ca.pem       # relative to this file
  listen_certificate: ../../certs/robot.pem
  listen_private_key: ../../certs/robot.key
  enable_mtls: true                             # every peer must present a certificate of this CA
acl:                                            # identities are the certificates' common names
  pipelines: [pipeline]                         # may command the robot
  viewers: [operator]                           # may watch status, never command
