# Wonik Allegro hand, left (16 joints, 4 fingers; no little finger). Data: ../shared (dex-urdf).
# The mirror image of allegro_right: the finger on the thumb's side is link_8..11 here, so it follows
# the human index finger (as in dex-retargeting's allegro_hand_left config).
name: allegro_left
urdf: ../../../shared/data/urdf/allegro_hand/allegro_hand_left.urdf
palm_frame: palm
fingers:
  thumb: {tip_frame: link_15.0_tip, human: thumb}
  index: {tip_frame: link_11.0_tip, human: index}
  middle: {tip_frame: link_7.0_tip, human: middle}
  ring: {tip_frame: link_3.0_tip, human: ring}
scale: 1.6   # the human→robot scaling factor of dex-retargeting's config for this hand
hand_axes: auto   # finds the left hand's mirrored axes (a reflection) from the URDF's geometry
self_collision: true   # fingers kept apart in the solve (capsules; 0 colliding frames on the real motion)
