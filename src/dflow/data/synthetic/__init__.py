"""The procedural data sets that stand in for data that cannot be redistributed: `spl` renders the
RoboCup SPL benchmark (generate_synthetic_spl), `smd` the Singapore Maritime Dataset's on-board videos
(generate_synthetic_smd)."""
