# @package model
# yuv: single flow (paper appendix, Table "Experiment Settings")
colours: [yuv]
