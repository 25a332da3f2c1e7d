# heritage3d label schema: the single source of part labels for every stage.
#
# id      integer written into label maps, COCO category ids and the 3D model's
#         `scalar_label` (1..254; 0 and 255 are reserved, see below)
# name    lower-case identifier used in COCO exports, file names and the CLI
# color   display colour, [r, g, b] 0..255
# mirror  the label a horizontal image flip turns this one into (the statue's
#         anatomical left <-> right), or null
# in_statue  (parts, default true) false: the label is indexed and exported as a
#         part of its own but is not part of the `statue` mask or the body. The
#         default `plinth` is such a label (museums catalogue a base apart from the
#         figure); set `in_statue: true` to merge it back into the statue, e.g. for
#         a base carved as part of the work.
#
# Reserved values in label maps and point clouds:
#   0   body:  statue surface that belongs to no named part
#   255 background: not the statue (label maps only)
# The `statue` entry is the whole object (parts + body); the segmenter learns it
# so that background can be masked. It never appears in a label map.
body:
  id: 0
  name: body
  color: [170, 170, 170]
statue:
  id: 6
  name: statue
  color: [90, 90, 200]
parts:
  - {id: 1, name: face,       color: [230, 60, 60],  mirror: null}
  - {id: 2, name: left_hand,  color: [60, 180, 75],  mirror: right_hand}
  - {id: 3, name: right_hand, color: [255, 225, 25], mirror: left_hand}
  - {id: 4, name: left_leg,   color: [0, 130, 200],  mirror: right_leg}
  - {id: 5, name: right_leg,  color: [245, 130, 48], mirror: left_leg}
  - {id: 7, name: plinth,     color: [150, 110, 70], mirror: null, in_statue: false}
