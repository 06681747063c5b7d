//! Scratch probe (not a test): the sparse encoder's real active-site counts per map on the bench frame
//! (`SyntheticFrame` of N points, seed 1, as `bevdilation bench`), from the CPU references (voxelize,
//! strided output sites): what the strided maps' capacities must hold for nothing to be dropped.
//! `cargo bench --bench encoder_sites -- configs/bevdilation-nuscenes.json 250000`
use bevdilation::model::config::Config;
use bevdilation::model::profile::SyntheticFrame;
use bevdilation::ops::voxelize::VoxelizeDesc;
use bevdilation::reference::{sparse_conv, voxelize};

fn main() {
    let mut args = std::env::args().filter(|a| a != "--bench").skip(1);
    let config = args.next().unwrap_or_else(|| "configs/bevdilation-nuscenes.json".into());
    let points: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(250_000);
    let cfg = Config::load(std::path::Path::new(&config)).unwrap();
    let frame = SyntheticFrame::new(&cfg, points, 1).unwrap();
    let vox = voxelize::voxelize(&frame.points, &VoxelizeDesc::from_config(&cfg));
    let d = &cfg.derived;
    let mut sites = vox.coords.clone();
    let mut shape = d.sparse_shape;
    println!("voxels: {} on {shape:?}", sites.len());
    let step = |name: &str, sites: &mut Vec<[i32; 4]>, shape: &mut [usize; 3], k, s, p, ch: usize| {
        let out = sparse_conv::out_sites(sites, *shape, k, s, p);
        *shape = sparse_conv::out_shape(*shape, k, s, p);
        println!(
            "{name}: {} sites on {shape:?} ({:.1} MiB as [n, {ch}] f32, {:.2} x the inputs)",
            out.len(),
            (out.len() * ch * 4) as f64 / (1 << 20) as f64,
            out.len() as f64 / sites.len() as f64
        );
        *sites = out;
    };
    for (i, st) in d.encoder.iter().enumerate() {
        if let Some(down) = &st.down {
            step(
                &format!("stage {} down", i + 1),
                &mut sites,
                &mut shape,
                [3; 3],
                [2; 3],
                down.padding_zyx,
                down.channels,
            );
        }
    }
    let c = cfg.lidar.encoder.output_channels;
    step("conv_out", &mut sites, &mut shape, [3, 1, 1], [2, 1, 1], [0; 3], c);
    step("conv_out_to_bev", &mut sites, &mut shape, [2, 1, 1], [1; 3], [0; 3], c);
}
