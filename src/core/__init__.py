"""What every layer shares and none owns: the robot's parts and their label format, the training loop."""
