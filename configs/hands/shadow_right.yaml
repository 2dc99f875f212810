# Shadow dexterous hand, right (24 joints with 2 at the wrist). Data: ../shared (dex-urdf).
name: shadow_right
urdf: ../../../shared/data/urdf/shadow_hand/shadow_hand_right.urdf
palm_frame: palm
fingers:
  thumb: {tip_frame: thtip, human: thumb}
  index: {tip_frame: fftip, human: index}
  middle: {tip_frame: mftip, human: middle}
  ring: {tip_frame: rftip, human: ring}
  little: {tip_frame: lftip, human: pinky}
scale: 1.2   # the human→robot scaling factor of dex-retargeting's config for this hand
hand_axes: auto
self_collision: true   # fingers kept apart in the solve (capsules; 0 colliding frames on the real motion)
