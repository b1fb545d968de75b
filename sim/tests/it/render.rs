//! The Figure 10 picture: written, decodable, of the map's size, with the path and markers drawn.

use super::builtin;
use sim::config::SimConfig;
use sim::env::{Env, Start};
use sim::render::{render_png, END_RGB, PATH_RGB, START_RGB, UNKNOWN_RGB};
use sim::robot::pose;

fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buffer = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buffer).unwrap();
    buffer.truncate(info.buffer_size());
    (info.width, info.height, buffer)
}

fn has_color(rgb: &[u8], color: [u8; 3]) -> bool {
    rgb.chunks_exact(3).any(|p| p == color)
}

#[test]
fn the_picture_shows_the_map_the_path_and_the_markers() {
    let config = SimConfig::default();
    let truth = builtin("obstacles");
    let mut env = Env::with_map(&config, truth.clone());
    env.reset(1, &Start::Pose(pose(13.0, 5.0, 1.0))).unwrap();
    for _ in 0..20 {
        env.step([0.4, 0.1]).unwrap();
    }
    let png = render_png(&truth, Some(env.occupancy()), env.path(), 2);
    let (w, h, rgb) = decode(&png);
    assert_eq!((w as usize, h as usize), (truth.width() * 2, truth.height() * 2));
    for color in [PATH_RGB, START_RGB, END_RGB, UNKNOWN_RGB, [255, 255, 255]] {
        assert!(has_color(&rgb, color), "colour {color:?} missing");
    }
    // The ground truth alone has no unknown space.
    let (_, _, plain) = decode(&render_png(&truth, None, &[], 1));
    assert!(!has_color(&plain, UNKNOWN_RGB));
}
