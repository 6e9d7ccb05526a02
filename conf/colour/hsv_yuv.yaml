# @package model
# hsv_yuv: double flow (paper appendix, Table "Experiment Settings")
colours: [hsv, yuv]
