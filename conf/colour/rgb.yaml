# @package model
# rgb: single flow (paper appendix, Table "Experiment Settings")
colours: [rgb]
