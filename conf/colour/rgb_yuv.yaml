# @package model
# rgb_yuv: double flow (paper appendix, Table "Experiment Settings")
colours: [rgb, yuv]
