"""What a person looks at: learning curves, the pose strip, videos and the Foxglove live view."""
