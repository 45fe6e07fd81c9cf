//! A safe reader for the pickle streams inside PyTorch `.pth` files.
