//! RGB frames and a tiny software rasteriser (no window system, no fonts), enough for
//! environments to draw themselves into GIFs.

/// An RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbFrame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height * 3` bytes, top row first.
    pub pixels: Vec<u8>,
}

/// An RGB colour.
pub type Rgb = [u8; 3];

impl RgbFrame {
    /// A frame filled with one colour.
    pub fn new(width: usize, height: usize, fill: Rgb) -> Self {
        let mut pixels = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            pixels.extend_from_slice(&fill);
        }
        Self { width, height, pixels }
    }

    /// The colour at `(x, y)`, if inside the frame.
    pub fn get(&self, x: usize, y: usize) -> Option<Rgb> {
        (x < self.width && y < self.height).then(|| {
            let i = (y * self.width + x) * 3;
            [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
        })
    }

    /// Sets one pixel; coordinates outside the frame are ignored.
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills the axis-aligned rectangle `[x0, x1) x [y0, y1)`.
    pub fn fill_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        let (xa, xb) = (x0.min(x1).round() as i64, x0.max(x1).round() as i64);
        let (ya, yb) = (y0.min(y1).round() as i64, y0.max(y1).round() as i64);
        for y in ya..yb {
            for x in xa..xb {
                self.put(x, y, c);
            }
        }
    }

    /// Fills a convex or concave polygon (even-odd rule, pixel centres).
    pub fn fill_polygon(&mut self, pts: &[(f64, f64)], c: Rgb) {
        if pts.len() < 3 {
            return;
        }
        let ymin = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as i64;
        let ymax = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max).ceil().min(self.height as f64) as i64;
        let mut xs = Vec::new();
        for y in ymin..ymax {
            let yc = y as f64 + 0.5;
            xs.clear();
            for i in 0..pts.len() {
                let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                if (a.1 <= yc && b.1 > yc) || (b.1 <= yc && a.1 > yc) {
                    xs.push(a.0 + (yc - a.1) / (b.1 - a.1) * (b.0 - a.0));
                }
            }
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks(2) {
                if let [xa, xb] = pair {
                    let (start, end) = ((xa - 0.5).ceil() as i64, (xb - 0.5).floor() as i64);
                    for x in start..=end {
                        self.put(x, y, c);
                    }
                }
            }
        }
    }

    /// Fills a disc.
    pub fn fill_circle(&mut self, cx: f64, cy: f64, r: f64, c: Rgb) {
        let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
        let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// Draws a thick line segment as a filled quadrilateral with round caps.
    pub fn draw_line(&mut self, a: (f64, f64), b: (f64, f64), width: f64, c: Rgb) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = (dx * dx + dy * dy).sqrt();
        let h = width / 2.0;
        if len > 1e-9 {
            let (nx, ny) = (-dy / len * h, dx / len * h);
            self.fill_polygon(
                &[(a.0 + nx, a.1 + ny), (b.0 + nx, b.1 + ny), (b.0 - nx, b.1 - ny), (a.0 - nx, a.1 - ny)],
                c,
            );
        }
        if width > 2.0 {
            self.fill_circle(a.0, a.1, h, c);
            self.fill_circle(b.0, b.1, h, c);
        }
    }

    /// Draws a polyline.
    pub fn draw_polyline(&mut self, pts: &[(f64, f64)], width: f64, c: Rgb) {
        for w in pts.windows(2) {
            self.draw_line(w[0], w[1], width, c);
        }
    }

    /// Flips the frame vertically (for drawing in y-up coordinates, as Gymnasium does).
    pub fn flip_vertical(&mut self) {
        let row = self.width * 3;
        for y in 0..self.height / 2 {
            let (top, bottom) = self.pixels.split_at_mut((self.height - 1 - y) * row);
            top[y * row..(y + 1) * row].swap_with_slice(&mut bottom[..row]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rect_polygon_circle_cover_expected_pixels() {
        let mut f = RgbFrame::new(20, 10, [255, 255, 255]);
        f.fill_rect(2.0, 2.0, 5.0, 4.0, [0, 0, 0]);
        assert_eq!(f.get(2, 2), Some([0, 0, 0]));
        assert_eq!(f.get(4, 3), Some([0, 0, 0]));
        assert_eq!(f.get(5, 3), Some([255, 255, 255]));
        f.fill_polygon(&[(10.0, 0.0), (20.0, 0.0), (20.0, 10.0), (10.0, 10.0)], [1, 2, 3]);
        assert_eq!(f.get(15, 5), Some([1, 2, 3]));
        assert_eq!(f.get(9, 5), Some([255, 255, 255]));
        f.fill_circle(5.0, 7.0, 2.0, [9, 9, 9]);
        assert_eq!(f.get(5, 7), Some([9, 9, 9]));
        assert_eq!(f.get(0, 9), Some([255, 255, 255]));
        f.put(-1, 100, [0, 0, 0]);
        assert_eq!(f.get(20, 0), None);
    }

    #[test]
    fn flip_swaps_rows() {
        let mut f = RgbFrame::new(2, 3, [0, 0, 0]);
        f.put(0, 0, [7, 7, 7]);
        f.flip_vertical();
        assert_eq!(f.get(0, 2), Some([7, 7, 7]));
        assert_eq!(f.get(0, 0), Some([0, 0, 0]));
    }
}
