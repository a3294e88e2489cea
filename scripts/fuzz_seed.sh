#!/usr/bin/env bash
# Seeds fuzz/corpus/<target>/ from the shared data (small files only) and synthetic examples.
set -euo pipefail
cd "$(dirname "$0")/.."
data="${POSEPIPE_SHARED_DATA:-../shared/data}"
mkdir -p fuzz/corpus/{pcd,ply,lzf,depth_png}
cp "$data/pcl/bunny.pcd" "$data/pcl/milk.pcd" fuzz/corpus/pcd/
head -c 20000 "$data/open3d-fixtures/icp_target.pcd" > fuzz/corpus/pcd/icp_target_head.pcd
cargo run -q --release -p posepipe-cli -- demo --out target/fuzz-seed >/dev/null
shopt -s nullglob
for f in target/fuzz-seed/synth/models/*.ply; do head -c 4000 "$f" > "fuzz/corpus/ply/$(basename "$f").head"; done
# (dd, not tail | head: under pipefail the pipe's writer dies of SIGPIPE.)
bytes() { dd if="$1" iflag=skip_bytes,count_bytes skip="$2" count="$3" status=none; }
bytes "$data/pcl/milk.pcd" 219 4000 > fuzz/corpus/lzf/milk_block
cp "$data"/uw/rgbd-cropped-dataset/apple/apple_1/apple_1_1_1_depthcrop.png fuzz/corpus/depth_png/
mkdir -p fuzz/corpus/{mat5,modeldb}
cp "$data/uw/rgbd-scenes/table/table_1.mat" fuzz/corpus/mat5/
cargo run -q --release -p posepipe-cli -- build-db --dataset "$data/uw/rgbd-cropped-dataset" \
  --format uw-object --views 1 --out fuzz/corpus/modeldb/uw.ppdb >/dev/null
bytes fuzz/corpus/modeldb/uw.ppdb 32 4000 > fuzz/corpus/modeldb/uw_payload_head
mkdir -p fuzz/corpus/{bop_json,launch_config,classifier_file,color_image,messages}
# BOP JSON: the demo's files of one scene, joined by 0xFF as the target splits them.
s=target/fuzz-seed/synth
if [ -d "$s/test/000000" ]; then
  { cat "$s/camera.json"; printf '\xff'; cat "$s/test/000000/scene_camera.json"; printf '\xff'
    cat "$s/test/000000/scene_gt.json"; printf '\xff'; cat "$s/test/000000/scene_gt_info.json"
    printf '\xff'; cat "$s/models/models_info.json"; } > fuzz/corpus/bop_json/demo_scene
fi
cp deploy/*.toml fuzz/corpus/launch_config/
[ -f target/fuzz-seed/classifier.json ] && head -c 20000 target/fuzz-seed/classifier.json > fuzz/corpus/classifier_file/demo_head.json
cp "$data"/uw/rgbd-cropped-dataset/apple/apple_1/apple_1_1_1_crop.png fuzz/corpus/color_image/
for i in 0 1 2 3 4 5 6 7 8; do printf "\\x0$i\\x10\\x00" > "fuzz/corpus/messages/kind$i"; head -c 4000 /dev/zero >> "fuzz/corpus/messages/kind$i"; done
