# The project's own five-finger hand (simple geometry), the default of `teleop demo`.
name: default_hand
description: synergy-teleop's anthropomorphic 20-joint test hand
urdf: default_hand/default_hand.urdf
palm_frame: palm
fingers:
  thumb: {tip_frame: thumb_tip, human: thumb}
  index: {tip_frame: index_tip, human: index}
  middle: {tip_frame: middle_tip, human: middle}
  ring: {tip_frame: ring_tip, human: ring}
  pinky: {tip_frame: pinky_tip, human: pinky}
scale: auto
hand_axes: auto
