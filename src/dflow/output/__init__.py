"""What dflow writes for people to read: markdown tables and images of frames, masks and drift."""
