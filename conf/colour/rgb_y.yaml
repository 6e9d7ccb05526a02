# @package model
# rgb_y: double flow (paper appendix, Table "Experiment Settings")
colours: [rgb, y]
