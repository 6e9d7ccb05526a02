# @package model
# rgb_hsv: double flow (paper appendix, Table "Experiment Settings")
colours: [rgb, hsv]
