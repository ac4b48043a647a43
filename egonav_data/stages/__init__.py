"""The pure stages, in the order data flows through them: sync (the 20 Hz grid and segments),
keyframes, depth cleanup, semantics, point cloud, memory (the keyframe window), panorama.
Each takes arrays and small records and returns them; none touches the disk."""
