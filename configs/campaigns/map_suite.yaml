# The map suite of bench/map_suite.py: 13 maps of every class in calm air and the light and gusty wind files,
# every method: 8 x 13 x 3 x 3 = 936 missions (about 2 h on the two cores of a 2-core machine).
name: map_suite
scenarios:
  - map_class: all
    seeds: 13
winds: [calm, light, gusty]
methods: [proposed, apf-fixed, mass-point]
