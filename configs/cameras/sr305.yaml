# Intel RealSense SR305 (coded light) depth camera of the shared SR305 hand sequences.
name: sr305
width: 640
height: 480
fx: 476.007
fy: 476.007
cx: 313.683
cy: 242.755
depth_scale: 0.000125   # metres per unit: 0.125 mm
registered: true        # depth only; no colour images
