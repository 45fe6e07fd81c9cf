//! Loading RDD weights: PyTorch `.pth` zip files and `.safetensors`.
