# Inspire hand, left: the mirror image of inspire_right (12 joints of which 6 mimic others, 6
# actuated). Data: ../shared (dex-urdf).
name: inspire_left
urdf: ../../../shared/data/urdf/inspire_hand/inspire_hand_left.urdf
palm_frame: hand_base_link
fingers:
  thumb: {tip_frame: thumb_tip, human: thumb}
  index: {tip_frame: index_tip, human: index}
  middle: {tip_frame: middle_tip, human: middle}
  ring: {tip_frame: ring_tip, human: ring}
  pinky: {tip_frame: pinky_tip, human: pinky}
scale: 1.15  # the human→robot scaling factor of dex-retargeting's config for this hand
hand_axes: auto   # finds the left hand's mirrored axes (a reflection) from the URDF's geometry
refine_iterations: 1   # 6 actuated joints: one fingertip IK iteration after the synergy map is enough
self_collision: true   # fingers kept apart in the solve (capsules; 0 colliding frames on the real motion)
