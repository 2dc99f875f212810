# Microsoft Kinect v1 depth camera (OpenNI default intrinsics), colour registered to depth.
name: kinect_v1
width: 640
height: 480
fx: 575.8157
fy: 575.8157
cx: 319.5
cy: 239.5
depth_scale: 0.001      # metres per unit: millimetres
registered: true
