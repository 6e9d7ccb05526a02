# @package model
# hsv: single flow (paper appendix, Table "Experiment Settings")
colours: [hsv]
