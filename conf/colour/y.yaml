# @package model
# y: single flow on the luma channel only
colours: [y]
