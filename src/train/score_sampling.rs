//! Bilinear sampling of a single-channel map at sub-pixel points, built from
//! candle ops so that the gradient reaches both the map and the points (as
//! PyTorch's `grid_sample(align_corners=True)` on pixel coordinates: pixel
//! centres at integers, taps outside the map count as zero).
use candle_core::{Result, Tensor};

/// `[N]` samples of `map` (`[1, 1, H, W]`) at `points` (`[N, 2]`, `(x, y)` in
/// pixels). The tap cells come from the detached points; the weights are
/// built from `points` itself, so positions get the bilinear slope as gradient.
pub fn bilinear_at(map: &Tensor, points: &Tensor) -> Result<Tensor> {
    let (_, _, h, w) = map.dims4()?;
    let device = map.device();
    let flat = map.flatten_all()?;
    let xy = points.detach().to_vec2::<f32>()?;
    let n = xy.len();
    let origin: Vec<f32> = xy.iter().flat_map(|p| [p[0].floor(), p[1].floor()]).collect();
    let fraction = (points - Tensor::from_vec(origin.clone(), (n, 2), device)?)?;
    let tx = fraction.narrow(1, 0, 1)?.squeeze(1)?;
    let ty = fraction.narrow(1, 1, 1)?.squeeze(1)?;
    let mut sum = Tensor::zeros(n, map.dtype(), device)?;
    for (dx, dy) in [(0i64, 0i64), (1, 0), (0, 1), (1, 1)] {
        let mut ids = Vec::with_capacity(n);
        let mut inside = Vec::with_capacity(n);
        for o in origin.chunks_exact(2) {
            let (x, y) = (o[0] as i64 + dx, o[1] as i64 + dy);
            let ok = x >= 0 && y >= 0 && x < w as i64 && y < h as i64;
            ids.push(if ok { (y as usize * w + x as usize) as u32 } else { 0 });
            inside.push(if ok { 1f32 } else { 0.0 });
        }
        let taps = flat.index_select(&Tensor::from_vec(ids, n, device)?, 0)?;
        let taps = (taps * Tensor::from_vec(inside, n, device)?)?;
        let wx = if dx == 0 { tx.affine(-1.0, 1.0)? } else { tx.clone() };
        let wy = if dy == 0 { ty.affine(-1.0, 1.0)? } else { ty.clone() };
        sum = (sum + (taps * wx)?.mul(&wy)?)?;
    }
    Ok(sum)
}

/// `[N, 2]` tensor of fixed points (no graph).
pub fn points_tensor(points: &[[f32; 2]], device: &candle_core::Device) -> Result<Tensor> {
    Tensor::from_vec(points.iter().flatten().copied().collect::<Vec<_>>(), (points.len(), 2), device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn samples_and_slopes_by_hand() {
        let dev = Device::Cpu;
        // [[0, 1], [2, 3]]: value x + 2y inside, zero-padded outside.
        let map = Var::new(&[[[[0f32, 1.0], [2.0, 3.0]]]], &dev).unwrap();
        let points = Var::new(&[[0.5f32, 0.5], [0.25, 1.0], [1.5, 0.0]], &dev).unwrap();
        let s = bilinear_at(map.as_tensor(), points.as_tensor()).unwrap();
        // (1.5, 0) is halfway between 1 and the zero padding.
        assert_eq!(s.to_vec1::<f32>().unwrap(), vec![1.5, 2.25, 0.5]);
        let grads = s.sum_all().unwrap().backward().unwrap();
        let g = grads.get(points.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        // d/dx = 1, d/dy = 2 inside; at (1.5, 0) the slope towards the padding is -1.
        assert_eq!(g[0], vec![1.0, 2.0]);
        assert_eq!(g[2][0], -1.0);
        let gm = grads.get(map.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Weights: (0.5,0.5) a quarter each; (0.25, 1) 0.75 / 0.25 on the bottom row; (1.5, 0) half on cell 1.
        assert_eq!(gm, vec![0.25, 0.75, 1.0, 0.5]);
    }
}
