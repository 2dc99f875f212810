# The pipeline's side of configs/bus/secure.yaml: it connects to the robot bridge over TLS and
# proves its identity (CN=pipeline) with its client certificate.
#   teleop run --source kinect --bus configs/bus/secure-pipeline.yaml --no-bridge
mode: peer
connect: [tls/127.0.0.1:7448]
session: lab
tls:
  root_ca_certificate: ../../certs/ca.pem
  connect_certificate: ../../certs/pipeline.pem
  connect_private_key: ../../certs/pipeline.key
  enable_mtls: true
  verify_name_on_connect: false                 # true when the robot's certificate names its host
