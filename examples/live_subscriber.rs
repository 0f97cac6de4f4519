//! Reads the results of a running `rigidflow live` (any run id) from shared memory and
//! prints each pair's camera motion and rigid ratio: the consumer side of the live
//! pipeline, for programs that react to motion. Samples are read in place and decoded
//! once into owned planes (`PairMsg`: optical flow, ego-motion flow, projected and 3D
//! scene flow, rigidity, C1).
//!
//!     rigidflow live --from LOG.mcap --realtime --run-id cam0 &
//!     cargo run --release --example live_subscriber -- cam0

use std::time::Duration;

use rigidflow::pipeline::graph::{GraphConfig, PAIRS};
use rigidflow::pipeline::messages::PairMsg;
use rigidflow::pipeline::transport::{Received, Transport};
use rigidflow::refine::pair::rigid_ratio;

fn main() -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let run_id = std::env::args().nth(1).unwrap_or_else(|| "live".into());
    let transport = Transport::iceoryx2(&run_id)?;
    let mut pairs = transport.subscriber::<PairMsg>(PAIRS, &GraphConfig::live().channel())?;
    println!("waiting for pairs on rigidflow/{run_id}/{PAIRS}/pair");
    loop {
        match pairs.recv(Duration::from_secs(30))? {
            Received::Item(p) => {
                let c1 = &p.result.cam1_from_cam0;
                println!(
                    "pair {:>5}  stamp {:>20}  t = {:>8.4} {:>8.4} {:>8.4} m  rot {:>6.3}°  rigid {:>5.1} %",
                    p.pair_index,
                    p.stamp_ns,
                    c1.translation.x,
                    c1.translation.y,
                    c1.translation.z,
                    c1.rotation.angle().to_degrees(),
                    100.0 * rigid_ratio(&p.result.rigidity)
                );
            }
            Received::End => break,
            Received::Timeout => println!("no pair for 30 s; still waiting"),
        }
    }
    println!("the live run ended; {} samples missed", pairs.dropped());
    Ok(())
}
