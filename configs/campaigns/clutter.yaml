# 200 missions over the clutter map classes: every class, two winds, the proposed method against MOPSO over
# mass points, seeded maps. The grid is 8 classes x 7 maps x 2 winds x 2 methods = 224 missions; a seeded sample
# of 200 of them is flown. `gcs campaign clutter` (about 25 min on one core of a 2-core machine).
name: clutter
description: the clutter map classes, calm and gusty, proposed against mass-point
scenarios:
  - map_class: all
    seeds: 7
winds: [calm, gusty]
methods: [proposed, mass-point]
sample: {count: 200, seed: 0}
worst: 5
