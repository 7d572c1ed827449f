//! The bird-view map picture (`bench town map`): lanes, markings, sidewalks, buildings,
//! vegetation, traffic lights and junction ids, rasterised from the exact geometry.
//! North is up. Later stages draw trajectories and events on the same canvas
//! (`town::draw::MapCanvas`).

use super::Town;
use super::draw::MapCanvas;
use super::network::{MarkingKind, PieceKind};
use image::Rgb;

fn c8(c: [f64; 3]) -> Rgb<u8> {
    Rgb([(c[0] * 255.0).round() as u8, (c[1] * 255.0).round() as u8, (c[2] * 255.0).round() as u8])
}

impl Town {
    /// Draws the town at `scale` pixels per metre.
    pub fn map_canvas(&self, scale: f64) -> MapCanvas {
        let st = &self.spec.style;
        let net = &self.network;
        let mut cv = MapCanvas::new(self.bounds(), scale, c8(st.ground));
        for p in &net.pieces {
            let c = match p.kind {
                PieceKind::Lane { .. } => c8(st.road),
                PieceKind::Junction { .. } => c8([st.road[0] * 0.9, st.road[1] * 0.9, st.road[2] * 0.9]),
                PieceKind::Sidewalk => c8(st.sidewalk),
            };
            cv.fill_poly(&p.poly, c);
        }
        for p in &net.curbs {
            cv.fill_poly(p, c8(st.curb));
        }
        for m in &net.markings {
            let c = match m.kind {
                MarkingKind::Centre => c8(st.centre_line),
                MarkingKind::Edge => c8(st.edge_line),
            };
            // Markings are thinner than a pixel at map scales: draw them at least one wide.
            cv.fill_poly(&m.poly, c);
            if scale < 8.0 {
                cv.polyline(&[m.poly.pts[0], m.poly.pts[1]], 1.0 / scale, c);
            }
        }
        for b in &self.props.buildings {
            let f = st.facades[b.facade].wall;
            cv.fill_poly(&b.poly, c8([f[0] * 0.8, f[1] * 0.8, f[2] * 0.8]));
        }
        for t in &self.props.trees {
            cv.disc(t.pos, if t.bush { 1.0 } else { t.height * 0.25 }, c8(st.vegetation.foliage));
        }
        for tl in &self.props.lights {
            cv.disc(tl.pos, 0.8, Rgb([230, 40, 30]));
        }
        for p in &self.props.parking_strips {
            cv.fill_poly(p, c8([st.road[0] * 1.1, st.road[1] * 1.1, st.road[2] * 1.1]));
        }
        for c in &self.props.parked {
            let paint = super::mjcf::CAR_PAINT[c.paint % super::mjcf::CAR_PAINT.len()];
            cv.fill_poly(&super::geom::ConvexPoly::rect(c.pos, super::geom::V2::from_angle(c.yaw), 2.2, 0.9), c8(paint));
        }
        if let Some(fu) = &self.spec.furniture {
            for b in &self.props.boundaries {
                cv.fill_poly(&b.poly, c8(fu.boundary_colour));
            }
            for l in &self.props.lamps {
                cv.disc(l.pos, 0.4, c8(fu.lamp));
            }
        }
        for (k, j) in net.junctions.iter().enumerate() {
            cv.label(j.pos, &format!("J{k}"), (scale.round() as u32).max(2), Rgb([255, 230, 90]));
        }
        cv
    }
}
