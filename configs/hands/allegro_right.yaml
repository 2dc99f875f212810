# Wonik Allegro hand, right (16 joints, 4 fingers; no little finger). Data: ../shared (dex-urdf).
name: allegro_right
urdf: ../../../shared/data/urdf/allegro_hand/allegro_hand_right.urdf
palm_frame: palm
fingers:
  thumb: {tip_frame: link_15.0_tip, human: thumb}
  index: {tip_frame: link_3.0_tip, human: index}
  middle: {tip_frame: link_7.0_tip, human: middle}
  ring: {tip_frame: link_11.0_tip, human: ring}
scale: 1.6   # the human→robot scaling factor of dex-retargeting's config for this hand
hand_axes: auto
self_collision: true   # fingers kept apart in the solve (capsules; 0 colliding frames on the real motion)
