"""The pose core: image -> keypoints -> optimization -> SMPL-X parameters. Imports no bpy."""
