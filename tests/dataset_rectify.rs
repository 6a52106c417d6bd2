//! EuRoC stereo rectification against OpenCV 5.1 (`cv2`) and on real ORB matches: the
//! `cv::stereoRectify` matrices, `cv::initUndistortRectifyMap` values, `cv::remap` pixels of
//! the first pair of `euroc/V1_01_easy_micro`, ORB-SLAM2's stereo `EuRoC.yaml` matrices, and
//! ORB stereo matches of a rectified pair (equal rows, plausible depths). Skips with a printed
//! reason when the shared data is absent.
//!
//! Every `CV_*` constant below was printed by
//! `python3 bench/rectify_opencv_reference.py $SLAMOPT_DATA/euroc/V1_01_easy_micro`
//! (OpenCV 5.1.0: `cv2.stereoRectify(K1, D1, K2, D2, (752, 480), R, T,
//! flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)` with `R, T` from `inv(T_BS1) @ T_BS0`,
//! `cv2.initUndistortRectifyMap(K, D, R_i, P_i[:, :3], size, cv2.CV_32F)`, and `cv2.remap(...,
//! cv2.INTER_LINEAR)` with the maps converted to `CV_16SC2` (fixed point) or as float maps;
//! the grids hold every 16th pixel from (x 5, y 7), 47 × 30 values, as hex).

mod support;

use std::path::PathBuf;

use nalgebra::{Matrix3, Matrix3x4, Matrix4};
use slamopt::dataset::frames::decode_grey;
use slamopt::dataset::{self, FrameOptions, GreyImage, Interpolation, Sensor, StereoRectification};
use slamopt::features::hamming_distance;
use slamopt::features::{ImageView, OrbExtractor, OrbParams};
use slamopt::slam::frame::{Frame, FrameCamera};

const EUROC: &str = "euroc/V1_01_easy_micro";

const CV_R1: [f64; 9] = [
    0.9999663475300326,
    -0.001422739138721599,
    0.008079580483489151,
    0.0013657418346424666,
    0.9999741760894848,
    0.007055629199250527,
    -0.008089410156935827,
    -0.007044357138828136,
    0.9999424675829173,
];
const CV_R2: [f64; 9] = [
    0.9999633526194371,
    -0.0036258118715555435,
    0.007755443660230135,
    0.00368039854725533,
    0.999968475277163,
    -0.0070358452512171675,
    -0.007729688520779978,
    0.007064130529499098,
    0.9999451734846436,
];
const CV_P1: [f64; 12] = [
    436.24429564709413,
    0.0,
    364.44123458862305,
    0.0,
    0.0,
    436.24429564709413,
    256.95167541503906,
    0.0,
    0.0,
    0.0,
    1.0,
    0.0,
];
const CV_P2: [f64; 12] = [
    436.24429564709413,
    0.0,
    364.44123458862305,
    -48.0208307332968,
    0.0,
    436.24429564709413,
    256.95167541503906,
    0.0,
    0.0,
    0.0,
    1.0,
    0.0,
];
const CV_Q: [f64; 16] = [
    1.0,
    0.0,
    0.0,
    -364.44123458862305,
    0.0,
    1.0,
    0.0,
    -256.95167541503906,
    0.0,
    0.0,
    0.0,
    436.24429564709413,
    0.0,
    0.0,
    9.084480401223257,
    -0.0,
];
const CV_LEFT_MAP: [(u32, u32, f64, f64); 6] = [
    (0, 0, 62.3691520690918, 34.31586456298828),
    (100, 50, 124.7405776977539, 59.48373794555664),
    (376, 240, 375.6275634765625, 227.37982177734375),
    (751, 479, 682.4749755859375, 427.5653991699219),
    (600, 400, 586.2216186523438, 379.7095642089844),
    (10, 470, 64.15230560302734, 426.2731628417969),
];
const CV_LEFT_FIXED_GRID: &str = concat!(
    "5f4e464c868f7b4a4c575a5c5f637c8a9dffffffffffffffffffffffffffffffffffffff88827e877f7c7c79787270",
    "5b6663546b9285474447525d61625f929cffffffffffffffffffffffffffffffffffffff7f888887817d8281767471",
    "47484a454791914c50585b5f5a625a8094fffffffffffffffffffffffffffffffffffff17e7a7c7f7a7d7d77757877",
    "635f5546458e8f434b50525b5f55566d8effffffffffffffffffffffffffffffffffff7674787c7776767679727271",
    "6a68635e5c7f8a42494f4e5d6263666c86fffffffffffffffff9ffffffffffffffff8c7d81898b807a7d7977746f69",
    "6a656b67646284543d3e45434b6279667affffffffffffffffe2fffffffffffffff56476777c7e7f838891898a855f",
    "696465666d5f7e6f46434e54517a87869190959ba09ea3b4b1a3afcda78eaaa8957b90938587847e7f7067655e6147",
    "6d65625d5b5d5d6840425663647d80838c8c96998cb0a8949db0ae9b9dbfb4839f92895982aa9d8878727c839d8e6a",
    "79756f6864635c664c435a676671788b818a948f949c7fb0b18793acab8e87aaa98a6f797d646989afab8c7059807e",
    "6d6462635f5b5b61494961675b6e77837f878d8d8b9796907dafaa8687a5a79c8382678aa8a0907e655965809d5e85",
    "6a6c67605c595b50494f5a6058656a727b7f85858a8d8e90928682aaa4847d8796948f8c7272889ba9ab977f676081",
    "6566625f5a575656485056575d7374837d818083888989899392967685a5997b8885766a9caf9b8663ff55fffee0a5",
    "6263645d5856554f3c4b514f82716c77767c797b8485848a8b8a918f88748a9d887f5f8c8770939fff2aff7363ff7d",
    "5e605a5f5b555554414a4f486c76726f727578747b7d7f8586898784839285787d8b5e887ba6916585ff684fff296b",
    "62615e60583669717174726f40797e6a7483717f7575797c7c827f837e84868e7578657097748c6629f5ff954fff7a",
    "55603b67736c777876777b777b808182837c433860617c7f7b7f767e8574838a776a616b7a8d884bffff2dff29ff56",
    "717e7178777b7c7d7e81848d88828989899293968f3027978e81394359667b717d5f60384a6c749983c7ff29f2c76e",
    "6f77797f807c818086868b88898c9593989e999f94956629919aa0a5a79968908587867288878b8b8b8e77f1ff7c65",
    "7b7c7b7c82818687898a8b9191949a959fa19fa39da3a2314ba9a3afa077b0ffb3addccd6f6872bd916d8a8a847d7a",
    "797c82848b8f8c887f908e9299999b999f9fa2acababa6a53c35a4a5aaacbdb9b1af8ad999d88126587f9e98698483",
    "8387899192989b9a9673315b7d9a99999c9ba3a7aaacaaae63473ba6a8aaeaff9ba8f4979bbbd2ddd8872597968a88",
    "898b8d8f9595a168c37b98a399a2a6a0a0a29da5a6a7afacb2383438a7a384c59fc8b292c1ff9ae3e8cfe2352c458b",
    "898c909391593b9e97a4a2aaa2a6a59c9f9ea2a0a7abaca99fabb458369f7ac7c0f9e5ebdffffdb0fffffffff8a755",
    "8b917a5de73b7f9ca5a9a7a5aaada8a3a59ea19aa0a1a5a3a5a8a15d346294f0ffffffffffffffdefffffdd7d1f4f0",
    "90492c448b88a1a6aab1a6a8aca4a7a5a79a9e97a1a2a59fa1a4a19d2f2f4ff6ffffeae9e6fffffffffce0fafec3ee",
    "25e82d9a969b99a4a8a3aba3a7a9a69c9da69da198a4a099999f95968aff2b2ecfffb8ffffffffebe2fafefdfff9f7",
    "279094949a9ca0a8a5a4a8a8a5a6a6a1aba19ba09e9da2a29b9c96989994ff2c2fffffebfdfffeffffffdbffffa99f",
    "8a8598979a9b9ba7a4a8a9a8a6aba6aaaaa6a3a7a099a0979d979e959c9a84867e848bbafffdfffffffedfd8f3ee9f",
    "8d9193979d98a4a0a8abaca3aaa7a1a9a09e9ea49a9d969796968e8f9597886f2bfb2aaaa4e8fffffffdfcd8d7fbe2",
    "8e91979a9f9da69ca5a9a9a7a0a3aaa69ca4a19c9c97999a98918d9c9a9994607b2e292bfaf5d7dbd6cdd3d6d0edfb",
);
const CV_LEFT_FLOAT_GRID: &str = concat!(
    "5f4e464c868f7b4a4c575a5c5f637c8a9cffffffffffffffffffffffffffffffffffffff88827e877e7c7c79787270",
    "5b6663546a9285474447525d61625f929cffffffffffffffffffffffffffffffffffffff7f888887817d8281767471",
    "47484a454791914c50585b5e59615a8094fffffffffffffffffffffffffffffffffffff27e7a7c7f7a7d7d77757876",
    "635f5546458e8f444b50525b5f55576d8effffffffffffffffffffffffffffffffffff7673787c7776767779727271",
    "6a68635e5c7f8a42494f4e5d6263666c86fffffffffffffffffaffffffffffffffff8c7d81898a807b7d7977746f69",
    "6a656b67646284553d3e45434b6179667affffffffffffffffe3fffffffffffffff56576777c7e7f838890898a855f",
    "696465666d5e7e6f46434e54517a87869190959ba09ea3b4b1a3afcda78ea9a8957b90928587847e7f7067655e6147",
    "6d65625d5b5d5d6840425663647d80838b8c96998cb1a8949db0ae9b9dbfb4839f92895982aa9d8878727c849d8e6a",
    "79756f6864635c664c435a676671788b818a948f949c7fb0b18793acab8e87aaa9896f797d646989afab8c7059807e",
    "6d6462635f5a5b61494961675b6e77837f878d8d8b9796907dafaa8687a5a79c8382678ba8a0907e665965809d5e85",
    "6a6c67605c595b50494f5a6058656a727b7f85858a8d8e90928682aaa4847d8796948f8c7272889ba9ab977f676081",
    "6566625f5a575656485056575e7374837d818083878989899392967685a5997b8885766a9caf9b8662ff56fffedea5",
    "6263645e5856554f3c4b514f82716c77767c797c8385848a8b8a918f88748a9d887f5f8c8770939fff2aff7464ff7d",
    "5e605a5f5b555554414a4f476c76726f727578747b7d7f8586898784839285787d8b5e887ba6916584ff694fff296b",
    "62615e60583669717174726f40797d6a7483717f7575797c7c827f837e84868e7578657097748c6629f6ff9550ff7a",
    "55603b67746c777876777b777b808182837c423860617c7f7b7f767e8574838a776a616b7a8d884bffff2dff29ff56",
    "717e7178777b7c7d7e81848d88828989899293968f3027978e81384359667b717d5f60374a6c749a82c6ff29f2c86e",
    "6f77797f807c818086868b88898c9593989e999f94956629919aa0a5a79a68908587867288878b8b8b8e77f0ff7b65",
    "7b7c7b7c82818687898a8b9191949a959fa19fa39da3a2314ba9a3afa077b0ffb3addccd6f6873bd916d898a847d7a",
    "797c82848b8f8c887f908e9299999b999f9fa2acababa6a53c35a4a5aaacbdb9b1af8ad999d98126587f9e98698483",
    "8387899192989a9a9673315b7d9a99999c9ba3a7aaacaaae62473ba6a8aaeaff9ba8f4979bbad2ddd8872597968a88",
    "898b8d8f9595a168c27b98a399a2a6a0a0a29da5a6a7afacb2383438a7a384c59fc8b192c1ff9ae3e8cfe2352c458b",
    "898c909391593b9f97a4a2aaa2a6a59c9f9ea2a0a7ababa99fabb458369f7ac7c0f9e5ebdefffdb0fffffffff8a755",
    "8b917a5de73c7e9ca5a9a7a5aaada8a3a49ea19aa0a1a5a3a5a8a15d346294f0ffffffffffffffddfffffdd7d1f4f0",
    "90482c458b88a0a6aab1a6a8aca4a7a5a79a9e97a1a2a59fa1a4a29d2f2f4ff6ffffeae9e6fffffffffce0fafec2ee",
    "25e82d9a969b99a4a8a3aba3a7a9a69c9da69da198a4a099999f95968aff2b2ecfffb8ffffffffebe2fafefdfff9f7",
    "279094949a9ca0a8a5a4a8a8a5a6a6a1aba19ba09e9da2a29b9c96989994ff2c2fffffebfdfffeffffffdbffffa99f",
    "8a8698979a9b9ba7a4a8a9a8a6aba6aaaaa6a3a6a0999f979d979e959c9a84867e848bbafffdfffffffedfd8f3ee9f",
    "8d9193969d98a4a0a9abaca3aaa7a1a9a09e9ea49a9d969796968e8f9597886f2bfb2aaaa3e8fffffffdfcd8d7fbe2",
    "8e91979a9f9da69ca5a9a9a7a0a3aaa69ca4a19c9c97999a98908d9c9a9994607b2e292bfaf5d8dbd7cdd3d6d0edfb",
);
const CV_RIGHT_MAP: [(u32, u32, f64, f64); 6] = [
    (0, 0, 76.06356048583984, 47.705928802490234),
    (100, 50, 138.13143920898438, 73.06285095214844),
    (376, 240, 388.51348876953125, 240.70401000976562),
    (751, 479, 695.761474609375, 438.58489990234375),
    (600, 400, 599.1968994140625, 391.628173828125),
    (10, 470, 77.56641387939453, 438.7684326171875),
];
const CV_RIGHT_FIXED_GRID: &str = concat!(
    "3b3c427377543d40484e4d4f536e668bfffffffffffffffffffffffffffffffffffff16e6e6c6f6f6f716b68676658",
    "595049677b703b383e445051526f7186ffffffffffffffffffffffffffffffffffff6e767275706c70716b65696542",
    "3c3c393d7c794044484c4e4e5055707fffffffffffffffffffffffffffffffffffff6b68666a69676f6c6965646250",
    "4c443a377879364141464e4e44485d78fffffffffffffffff8ffffffffffffffffb95f676568686467606760625c5b",
    "54504e4f6d74353c42404c4e524f5376ffffffffffffffffe9ffffffffffffffff5a6d707774716b68646365624955",
    "56595652507443303236373d5065535ffffffffffffffffabaffffffffffffffb85868656e727271767f7c786c4272",
    "5553565a4d6c603a373f46426a6f71797a7c8881818a97918c95a19376a085928a7774736f6f6d6b5d5a514e5b5a71",
    "53504c4b4e52593634474f5161696d7277807b6e9989798897907d8ea48c6c936f64517d9a817366626e81875f6b61",
    "5f5a55524d4e573f364b55525d687471717b7a7c816ba3897484998f767a9586715d6b60536380988f70586a3f6862",
    "50525150494d4f3c3c5054495a636f6c7675787a7e7e75739e8b6c778f8e767078588192877566504f5f7b87556f5d",
    "59544f4d4846433b3f4b504a525961666d6f6d787b7b7e7c6b7c91806f717982727b735d65768b958c78684f66666f",
    "56524f4a4647453a434649675d6066686c6c6c7078787b757b7d617d907a6872675e638d98806b2affaaffefc27760",
    "51504e494445402e3d4341625c5e63636567626a6d717579767980706781876d65578068658771ff5b45ff27ff5d69",
    "4e4a4b49474644333e3539526c665d5f625f6365696e727074716f7381656c665a5f6d74897444644dff23ff495b53",
    "514d4d4528565c5c605d593867645a636b6662635f6b6a686e6e6c6e716f7b615c655979618175cf2dffc667e8695d",
    "4a2c575f5a616162616463636b69696c622d3746586569666c676f6b64706870555a5e547569ff2cff25e9f1784b64",
    "665a615d66666969697274736f736f757e797b7b1f237b785f293f466959626f51532f475d53ff396be6fb27505f4d",
    "5f63696767686b6f70726d6e74797c7c8383817e793a748182878b8b5e4d816c736a4976747976747583ddff57543c",
    "6264656a6d70747174737475757f80847f85848c85332a898f8e925c67b8eb8cb4b2845127a08e6b5e72746d67655c",
    "656b6e72717675787a7a7d7d7c7f7985838b8d908e8e2d2290908d986b9c9393718eb070b036345ac4835c746d6d6d",
    "6f7077767b7a7b7b1f2c4f7c7d80848585878b8b909890262491888d63cf7eaa8bbd7b84aabab63224359277726d6b",
    "7173777b7c72a32a7882798487847c89858a848c919395672a26898c7fa0d188cb7cb9f097c0bfb7ac722421756e70",
    "747375522c7d758782888884848183868385878b938a88828b5824897aa49ecdc0bec9dde091d0e6dee6d4a2414d5e",
    "5b4bab40707e85878a86898c86878883848087848a858a8a8746284d84cadadfe2dcdafce6bcdde2d6b4b1cfcb613d",
    "2847627c7e85858a848c868487868780827c7f868b8287828d8325286dc9f0e7c6b7c2e2dddbd9d2b9d9d69ecdcda7",
    "55757a7b7f83878587888b848b88858085887f8583827f87827263f5223be8edadfffbfffbc7bbd3d3d8e1dcf9feff",
    "79787d7e82848783898a838b88858a808585858084887e83827d882b6627ceff9eebdaffdbe5fffffffffffffffff9",
    "747b7d7d818286808681867f8a86878486878383837f868380808181807781b5f7fffefffffffffffae4f2ffffffee",
    "7a75787f7f8183868487888787808885858585818284817c83d0fffffffffffffffff2e3e8ffffffffca9ea3aba78c",
    "7776767e7b7d7f7d81818a867f7d8a9fb3e1fffffffffffffffffffff9dadafeffffffe9c998aba199a0a28d94a194",
);
const CV_RIGHT_FLOAT_GRID: &str = concat!(
    "3b3c437377543d40484e4d4f536e668bfffffffffffffffffffffffffffffffffffff06e6e6c6f6f6f706b68676658",
    "595049677b703b383e445051526f7186ffffffffffffffffffffffffffffffffffff6e767275706c70716b65696542",
    "3c3c393d7c794044484c4e4e5055707fffffffffffffffffffffffffffffffffffff6b68666a68676f6c6965646250",
    "4c443a377879364141464e4e44485d78fffffffffffffffff9ffffffffffffffffb95f676568686467606760625c5b",
    "54504e4f6d74353c42404c4e524f5376ffffffffffffffffe9ffffffffffffffff5a6d707774716b68646365624955",
    "56595652507443303237373d5065535ffffffffffffffffabaffffffffffffffb85867656e727271767f7c786c4272",
    "5553565a4d6c603a373f46426a6f71797a7c8881818a97918c95a19376a085928a7774736f6f6d6b5d5a514e5b5a71",
    "53504c4b4e52593634474f5161696d72777f7b6d9989798897907d8ea48c6c936f64517d9a817366626e81875e6b61",
    "5f5a55524d4e573f364b55525d687471717a7a7c816ba3897484998f767a9586715d6b60536380988f70586a3f6862",
    "50525150494d4f3c3c5054495a646f6c7675787a7e7e75739e8b6c778f8f766f78588192877566504f5f7b87556f5d",
    "59544f4d4846433b3f4b504a525961666d6f6d787b7b7e7c6b7c91806f717982727b735d65768b958c78684f66666f",
    "56524f4a46474539434649675d6066686c6c6c7078787b757b7d617d907a6872675e638d98806b2affaaffeec27760",
    "51504e494445402e3d4341625b5e63636567626a6d717579767980706781876d65578068658771ff5b45ff27ff5d69",
    "4e4a4b49474644333f3539526c665d5f625f6365696e727074716f7381656c665a5f6d74897444644dff23ff495b53",
    "514d4d4527565c5c605d593867645a636b6762635f6b6a686e6e6c6e716f7b615c655979618175d02dffc767e8695d",
    "4a2c575f5a616162616463636b69696c622c3746586569666c676f6b64706870555a5e547569ff2cff25e9f2774b64",
    "665a615d66666969697274736f736f757e797b7c1f237b785f293f466a59626f51532f475d53ff386be6fa26505f4d",
    "5f63696767686b6f70726d6e74797c7c8383817e793a748182878b8b5e4d816c736a4976747976747583ddff57553c",
    "6264656a6d70747174737475757f80847f85848c85332a8a8f8e925c67b9ec8cb4b2845127a08e6b5e72746d67655c",
    "656b6e72717675787a7a7d7d7d7f7985838b8d908e8e2d2290908d986b9c9393718eb070b036335ac5835c746d6d6d",
    "6f7077767b7a7b7b1f2c4f7c7d80848585878b8b909890262491888d63cf7ea98bbd7b84aabab63324359277726d6b",
    "7173787b7c72a32a7882798487847c89858a848c919395682a26898d80a0d088cb7cb9f096c0bfb7ab732421756e70",
    "747375522c7d748782888884848183868385878b938a88828b5824897aa49ecdc0bec9dddf91d0e6dee6d4a2424d5e",
    "5b4baa40707e85878a86898c86878883848087848a848a8a8746284d83cadadfe2dcdafce6bcdde2d6b4b1cfca613d",
    "2847627c7e85858a848b868487868780827c7f868b8287828d8325286ec9f0e7c6b7c2e2dddbd9d2b9d9d69ecdcda7",
    "55757a7b7e83878587888b848b88858085887f8583827f87827263f4223be7edaefffbfffac7bbd3d3d8e0dcf9feff",
    "79787d7e82848783898a838b88858a808585858084887e83827d882b6527ceff9eebdaffdbe5fffffffffffffffff9",
    "747c7d7d818286808681867f8a85878486878383837f868380808181807781b5f7fffefffffffffffae4f2ffffffee",
    "7a75787f7f8183868487888787808885858585818284807c83d0fffffffffffffffff2e3e8ffffffffca9ea3aba78c",
    "7776767e7b7d7f7d81818a867f7d8a9eb3e1fffffffffffffffffffff9dadafeffffffe9c998aba199a0a28d94a194",
);

/// The first left image rectified by OpenCV with ORB-SLAM2's published LEFT.K|D|R|P
/// (`bench/rectify_opencv_reference.py DIR --orbslam2`), same grid as above.
const CV_ORBSLAM2_LEFT_FIXED_GRID: &str = concat!(
    "5c5b484158938d474a575e5e64615a939affffffffffffffffffffffffffffffffffffff827e7f827d777b7a787674",
    "64696262549290403f4b495159655f818effffffffffffffffffffffffffffffffffffff848c878d928c85757a7779",
    "4b515d5e568c91404c4e4f5a5c605c6f88ffffffffffffffffffffffffffffffffffffff757274706f7b76786f7574",
    "605b505252848d4b4d54594c535c667285ffffffffffffffffffffffffffffffffffff70767f837a7d777e78726f70",
    "534e4b49464d8f754c5360666e73777b7cffffffffffffffffffffffffffffffffffa1858a8b8f8d89887e7c74706d",
    "6c68695f5750817a4e4f51525b657a838e9298a8bde5ffffe1fcdffffffffffffff26e796d6d696e716f7575897e68",
    "746c6a6869576e76484d4d4e527c85858c949892ad9d9ba9b9a4a6adccb286c38ab68f9ea1867e7b858b7f776d6146",
    "6962636365605d6d574e474846668687878f9093977fbfa28d9bb9a4919cbba67aa6886f5a8daca282707870767555",
    "6d767069675f5f664d524650587a7c86858a929293949786b99f8991aba38788a5957c8681785e6882a3ab86666170",
    "726f69645c5d5a5447514f545a6d807b88858a8e8b91939b888ab49f80899fa79182645e8aa8b6ad8a6057637b5596",
    "686966615f5c5553484f535452807d787a85868a878d8d929993748eab997d7f829666a4a1727975929ba2897d5261",
    "6163625f5d5956513c4d55564f6677727a7d80828a858e938f8d958e7191a98f838d7a6e6e9ca593e0ff2eff32e3ee",
    "616361595d58575150544d504966757a7577757e827d818a8888878f8e82758c9c7f886c91777691d24bff37b4ff8e",
    "5c5e5c5b5a5d54405f5c645b6a897272757072777c7b7d7b7b848681878797738077798d7e8c9a76ff2bffc4fc4169",
    "575e635e50656c74787b76776524495d6370748480817e7c787a827f7e82837d8e737d807287717b2effdc36ff2a5e",
    "2d4e5f766e6e74797a7b7c7f85888687888e8982692f535a707381737f80767c866f71817a67794b2dc358ff28ff64",
    "71737179787e817a85858887898b8b8d8f9195999790555b958e928f5b32555e7a606e7f847c5235ffff2aff74af63",
    "72767e7e7a7f7f8285828b8d8e8d8c959ea2a19a9c995b3999a5a8a7a9aa61a3947e9227b680928d9087868484776f",
    "74797d7d8185868f8d8c9294978b959aa0a0a5a0a8a4a4322aacaaada4aab9ffffb092886e6991a7bebca78e87827c",
    "7c7c82878a8992928b90582b9598979aa0a1a2a2afa8afab4f2ea7aaa6aba5bbb2b290b3d78cec67282e839d868c83",
    "83898e9495999a999852355260979d9c9aa2a1a5a4a6acaeaadf2ea4a6a485ff95e2d9b4a5959291febf6e29a3888a",
    "87908e9392999628352ca2a5a5a1a0a077a19ca29fa5aea8b1ab2e31949f81c2ff97999fb7ffb2dceafaddaa2d285b",
    "898c8f9398492b4fa49fa1afa5aaa3a89ba3a39ea9a9a6a8a9a38481379fa5c4c9f9f9e6ebffffb3e6ffe0ebfee74d",
    "8d99895c53309ba0a1a7a3a9aab0a2a8aca1a0969fa3a4a0a6a6a748342da3f4fffffffffffffffdffffffffd6daf2",
    "8c3826b1636f9d9fa2aaaaa3ada8a3a4a79e989f9ba09fa09f9a9b9f31c92af2fbffeceba1ffffeefdffdcdefffff5",
    "9f42749797969aa3a7aaafa8abada2a2a2a2a19ca2a29d989d9e9f9599342d40fefff9ecffffffffffdcfafffffc9e",
    "448b8e9799a2a09ea8a5a9a1a6a0a29fab9ea29ea29e9d9b9d9a9b989699302c2effffb8fffffffffeffd8edffdaa0",
    "8b889799999b9aa7aaa6a7aaa9a8a5afaca69ca09a9c9e999e93968a9a9ca09e81817bafffffffffffffffdcf8f6aa",
    "8a8c929e9da1a39fa5a9a4a4aca8a6a09c9e9d9a9c9b97969a989a999a95a175302b28b9ada4d8e7fffffeddcff6ec",
    "8e8a96969f9ca49ea697a0aaa2a09e9a9ca099a7989498949495949797988d90a72d294af7fcf9f7f4dacdcfd9d0f8",
);

/// ORB-SLAM2's `Examples/Stereo/EuRoC.yaml` (raulmur/ORB_SLAM2), the keys slamopt reads.
const ORB_SLAM2_STEREO_EUROC: &str = "%YAML:1.0
Camera.fx: 435.2046959714599
Camera.fy: 435.2046959714599
Camera.cx: 367.4517211914062
Camera.cy: 252.2008514404297
Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0
Camera.width: 752
Camera.height: 480
Camera.fps: 20.0
Camera.bf: 47.90639384423901
Camera.RGB: 1
ThDepth: 35.0
LEFT.height: 480
LEFT.width: 752
LEFT.D: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data:[-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]
LEFT.K: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [458.654, 0.0, 367.215, 0.0, 457.296, 248.375, 0.0, 0.0, 1.0]
LEFT.R:  !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [0.999966347530033, -0.001422739138722922, 0.008079580483432283, 0.001365741834644127, 0.9999741760894847, 0.007055629199258132, -0.008089410156878961, -0.007044357138835809, 0.9999424675829176]
LEFT.P:  !!opencv-matrix
   rows: 3
   cols: 4
   dt: d
   data: [435.2046959714599, 0, 367.4517211914062, 0,  0, 435.2046959714599, 252.2008514404297, 0,  0, 0, 1, 0]
RIGHT.height: 480
RIGHT.width: 752
RIGHT.D: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data:[-0.28368365, 0.07451284, -0.00010473, -3.555907e-05, 0.0]
RIGHT.K: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [457.587, 0.0, 379.999, 0.0, 456.134, 255.238, 0.0, 0.0, 1]
RIGHT.R:  !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [0.9999633526194376, -0.003625811871560086, 0.007755443660172947, 0.003680398547259526, 0.9999684752771629, -0.007035845251224894, -0.007729688520722713, 0.007064130529506649, 0.999945173484644]
RIGHT.P:  !!opencv-matrix
   rows: 3
   cols: 4
   dt: d
   data: [435.2046959714599, 0, 367.4517211914062, -47.90639384423901, 0, 435.2046959714599, 252.2008514404297, 0, 0, 0, 1, 0]
ORBextractor.nFeatures: 1200
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
";

fn data_dir() -> Option<PathBuf> {
    support::shared_data(EUROC)
}

fn rectification(dir: &std::path::Path) -> StereoRectification {
    let sequence = dataset::open_sequence(dir, None).expect("opens");
    let rectified = sequence.rectification.expect("EuRoC stereo is rectified");
    assert!(rectified.computed);
    rectified.rectification
}

fn assert_close(what: &str, ours: &[f64], reference: &[f64], tolerance: f64) {
    assert_eq!(ours.len(), reference.len(), "{what}");
    for (i, (a, b)) in ours.iter().zip(reference).enumerate() {
        assert!(
            (a - b).abs() <= tolerance,
            "{what}[{i}]: ours {a}, OpenCV {b} (tolerance {tolerance})"
        );
    }
}

fn row_major3(m: &Matrix3<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

fn row_major34(m: &Matrix3x4<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

fn row_major4(m: &Matrix4<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

#[test]
fn rectification_matrices_equal_opencv() {
    let Some(dir) = data_dir() else { return };
    let r = rectification(&dir);
    assert_close("R1", &row_major3(&r.left.rotation), &CV_R1, 1e-12);
    assert_close("R2", &row_major3(&r.right.rotation), &CV_R2, 1e-12);
    assert_close("P1", &row_major34(&r.left.projection), &CV_P1, 1e-9);
    assert_close("P2", &row_major34(&r.right.projection), &CV_P2, 1e-9);
    assert_close("Q", &row_major4(&r.disparity_to_depth()), &CV_Q, 1e-9);
    assert!((r.bf() - 48.0208307332968).abs() < 1e-9, "bf {}", r.bf());
    // ORB-SLAM2's published rotations are OpenCV's (its P came from an older OpenCV).
    let settings =
        dataset::Settings::parse(std::path::Path::new("EuRoC.yaml"), ORB_SLAM2_STEREO_EUROC)
            .expect("ORB-SLAM2's stereo EuRoC.yaml parses");
    let published = settings.rectification.expect("LEFT/RIGHT matrices read");
    assert_close(
        "LEFT.R",
        &row_major3(&r.left.rotation),
        &row_major3(&published.left.rotation),
        1e-12,
    );
    assert_close(
        "RIGHT.R",
        &row_major3(&r.right.rotation),
        &row_major3(&published.right.rotation),
        1e-12,
    );
    let focal_gap = (r.rectified_pinhole().fx / published.rectified_pinhole().fx - 1.0).abs();
    assert!(
        focal_gap < 0.003,
        "focal length {focal_gap} from ORB-SLAM2's"
    );
}

#[test]
fn rectification_maps_equal_opencv() {
    let Some(dir) = data_dir() else { return };
    let rectifier = rectification(&dir)
        .maps(Interpolation::FixedPoint)
        .expect("maps");
    for (map, reference) in [
        (&rectifier.left, &CV_LEFT_MAP),
        (&rectifier.right, &CV_RIGHT_MAP),
    ] {
        for &(x, y, mx, my) in reference {
            let at = (y * map.width + x) as usize;
            // f32 maps: equal to a few ulps of OpenCV's.
            assert!(
                (f64::from(map.map_x[at]) - mx).abs() < 1e-3
                    && (f64::from(map.map_y[at]) - my).abs() < 1e-3,
                "map at ({x}, {y}): ours ({}, {}), OpenCV ({mx}, {my})",
                map.map_x[at],
                map.map_y[at]
            );
        }
    }
}

fn grid_of(image: &GreyImage) -> Vec<u8> {
    let mut grid = Vec::new();
    for y in (7..image.height).step_by(16) {
        for x in (5..image.width).step_by(16) {
            grid.push(image.pixels[(y * image.width + x) as usize]);
        }
    }
    grid
}

fn hex_bytes(hex: &str) -> Vec<u8> {
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex constant"))
        .collect()
}

/// Fraction of equal values and of values within ±1, after checking the lengths.
fn agreement(ours: &[u8], reference: &[u8]) -> (f64, f64) {
    assert_eq!(ours.len(), reference.len());
    let n = ours.len() as f64;
    let equal = ours.iter().zip(reference).filter(|(a, b)| a == b).count();
    let near = ours
        .iter()
        .zip(reference)
        .filter(|(a, b)| a.abs_diff(**b) <= 1)
        .count();
    (equal as f64 / n, near as f64 / n)
}

#[test]
fn rectified_pixels_equal_opencv_remap() {
    let Some(dir) = data_dir() else { return };
    let sequence = dataset::open_sequence(&dir, None).expect("opens");
    let options = FrameOptions {
        right: true,
        ..FrameOptions::default()
    };
    let frame = sequence
        .frame_reader(Sensor::Stereo, options)
        .expect("maps")
        .next()
        .expect("one frame")
        .expect("decodes");
    let right = frame.right.expect("right image");
    assert_eq!(grid_of(&frame.grey).len(), 47 * 30);
    for (side, image, reference) in [
        ("left", &frame.grey, CV_LEFT_FIXED_GRID),
        ("right", &right, CV_RIGHT_FIXED_GRID),
    ] {
        let (equal, near) = agreement(&grid_of(image), &hex_bytes(reference));
        // Measured: identical on every pixel (bench/rectify_opencv_reference.py --compare).
        assert!(
            equal >= 0.999 && near == 1.0,
            "{side}: equal {equal}, ±1 {near}"
        );
    }
    // The float interpolation against OpenCV 5.1's float-map remap.
    let rectified = sequence.rectification.as_ref().expect("rectified");
    let rectifier = rectified
        .rectification
        .maps(Interpolation::Float)
        .expect("maps");
    let entry = &sequence.frames_for(Sensor::Stereo)[0];
    let raw_left = decode_grey(&entry.image).expect("left");
    let raw_right = decode_grey(entry.right.as_ref().expect("right")).expect("right");
    let (left, right) = rectifier
        .rectify_pair(&raw_left, &raw_right)
        .expect("same size");
    for (side, image, reference) in [
        ("left", &left, CV_LEFT_FLOAT_GRID),
        ("right", &right, CV_RIGHT_FLOAT_GRID),
    ] {
        let (equal, near) = agreement(&grid_of(image), &hex_bytes(reference));
        assert!(
            equal >= 0.999 && near == 1.0,
            "{side}: equal {equal}, ±1 {near}"
        );
    }
    // Raw and rectified differ (the maps move pixels by up to ~70 px at the corners).
    let (equal_raw, _) = agreement(&grid_of(&raw_left), &hex_bytes(CV_LEFT_FIXED_GRID));
    assert!(
        equal_raw < 0.5,
        "raw image equals the rectified one on {equal_raw}"
    );
}

/// Mutual-best ORB matches (Hamming ≤ 50, no row constraint) → (Δv, disparity) per match.
fn free_matches(left: &GreyImage, right: &GreyImage) -> Vec<(f64, f64)> {
    let extract = |image: &GreyImage| {
        let mut extractor = OrbExtractor::new(OrbParams::default()).expect("ORB parameters");
        let view = ImageView::new(image.width as usize, image.height as usize, &image.pixels)
            .expect("view");
        extractor.extract(view).expect("ORB")
    };
    let (left_keys, left_desc) = extract(left);
    let (right_keys, right_desc) = extract(right);
    let best = |from: &[slamopt::features::Descriptor], to: &[slamopt::features::Descriptor]| {
        from.iter()
            .map(|d| {
                to.iter()
                    .enumerate()
                    .map(|(j, e)| (hamming_distance(d, e), j))
                    .min()
                    .map_or((u32::MAX, usize::MAX), |m| m)
            })
            .collect::<Vec<_>>()
    };
    let forward = best(&left_desc, &right_desc);
    let backward = best(&right_desc, &left_desc);
    forward
        .iter()
        .enumerate()
        .filter(|&(i, &(distance, j))| distance <= 50 && backward.get(j).map(|b| b.1) == Some(i))
        .map(|(i, &(_, j))| {
            let (l, r) = (&left_keys[i], &right_keys[j]);
            (f64::from(r.y - l.y), f64::from(l.x - r.x))
        })
        .collect()
}

fn view(image: &GreyImage) -> ImageView<'_> {
    ImageView::new(image.width as usize, image.height as usize, &image.pixels).expect("view")
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

#[test]
fn orb_matches_of_a_rectified_pair_lie_on_equal_rows_with_plausible_depths() {
    let Some(dir) = data_dir() else { return };
    let sequence = dataset::open_sequence(&dir, None).expect("opens");
    let stereo_settings = sequence.settings_for(Sensor::Stereo);
    let bf = stereo_settings.calibration.bf.expect("rectified bf");
    let options = FrameOptions {
        right: true,
        ..FrameOptions::default()
    };
    let frame = sequence
        .frame_reader(Sensor::Stereo, options)
        .expect("maps")
        .nth(10)
        .expect("eleventh frame")
        .expect("decodes");
    let right = frame.right.clone().expect("right");
    let matches = free_matches(&frame.grey, &right);
    assert!(matches.len() > 150, "{} matches", matches.len());
    let rows: Vec<f64> = matches.iter().map(|m| m.0.abs()).collect();
    let within_one = rows.iter().filter(|&&d| d <= 1.0).count() as f64 / rows.len() as f64;
    let median_rows = median(rows.clone());
    println!(
        "rectified: {} matches, median |dv| {median_rows:.3} px, {:.1} % within 1 px",
        matches.len(),
        100.0 * within_one
    );
    // Free matching keeps some wrong matches (repeated texture): most, not all, on the row.
    assert!(median_rows < 0.5, "median |dv| {median_rows}");
    assert!(within_one > 0.6, "{within_one} within 1 px");
    // Depths of the row-consistent matches: a room of a few metres (V1_01, Vicon room).
    let depths: Vec<f64> = matches
        .iter()
        .filter(|m| m.0.abs() <= 1.0 && m.1 > 0.0)
        .map(|m| bf / m.1)
        .collect();
    let positive = depths.len() as f64 / rows.iter().filter(|&&d| d <= 1.0).count() as f64;
    assert!(
        positive > 0.95,
        "{positive} of the matches have a positive disparity"
    );
    let median_depth = median(depths);
    println!("median depth {median_depth:.2} m");
    assert!(
        (1.0..8.0).contains(&median_depth),
        "median depth {median_depth} m"
    );

    // The raw pair: the same matching finds rows several pixels apart.
    let entry = &sequence.frames_for(Sensor::Stereo)[10];
    let raw_left = decode_grey(&entry.image).expect("left");
    let raw_right = decode_grey(entry.right.as_ref().expect("right")).expect("right");
    let raw_rows: Vec<f64> = free_matches(&raw_left, &raw_right)
        .iter()
        .map(|m| m.0.abs())
        .collect();
    let raw_within_one =
        raw_rows.iter().filter(|&&d| d <= 1.0).count() as f64 / raw_rows.len() as f64;
    let raw_median = median(raw_rows);
    println!(
        "raw: median |dv| {raw_median:.3} px, {:.1} % within 1 px",
        100.0 * raw_within_one
    );
    assert!(
        raw_median > 2.0 * median_rows.max(0.25),
        "raw median |dv| {raw_median}"
    );
    assert!(
        raw_within_one < within_one / 2.0,
        "raw: {raw_within_one} within 1 px"
    );

    // ORB-SLAM2's stereo matching on the rectified pair gives depths for many features.
    let camera = FrameCamera::from_settings(&stereo_settings);
    let mut left_extractor = OrbExtractor::new(OrbParams::default()).expect("ORB");
    let mut right_extractor = OrbExtractor::new(OrbParams::default()).expect("ORB");
    let stereo = Frame::stereo(
        0,
        view(&frame.grey),
        view(&right),
        frame.stamp,
        &mut left_extractor,
        &mut right_extractor,
        &camera,
    )
    .expect("stereo frame");
    let with_depth: Vec<f64> = stereo
        .depth()
        .iter()
        .filter(|&&d| d > 0.0)
        .map(|&d| f64::from(d))
        .collect();
    println!(
        "Frame::stereo: {} of {} with depth",
        with_depth.len(),
        stereo.len()
    );
    assert!(
        with_depth.len() * 4 > stereo.len(),
        "{} with depth",
        with_depth.len()
    );
    let median_stereo = median(with_depth);
    assert!(
        (1.0..8.0).contains(&median_stereo),
        "median depth {median_stereo} m"
    );
}

#[test]
fn settings_with_left_right_matrices_drive_the_rectification() {
    let Some(dir) = data_dir() else { return };
    let settings_path = std::env::temp_dir().join(format!(
        "slamopt_rectify_orbslam2_euroc_{}.yaml",
        std::process::id()
    ));
    std::fs::write(&settings_path, ORB_SLAM2_STEREO_EUROC).expect("write settings");
    let sequence = dataset::open_sequence(&dir, Some(&settings_path)).expect("opens");
    let rectified = sequence.rectification.as_ref().expect("from the settings");
    assert!(!rectified.computed);
    assert_eq!(rectified.source, settings_path);
    let stereo = sequence.settings_for(Sensor::Stereo);
    assert_eq!(stereo.calibration.fx, 435.2046959714599);
    assert_eq!(stereo.calibration.bf, Some(47.90639384423901));
    assert_eq!(stereo.calibration.k1, 0.0);
    assert!(
        sequence.settings.skipped.is_empty(),
        "{:?}",
        sequence.settings.skipped
    );
    // The rectified frames use these matrices: equal to OpenCV's remap with them.
    let frame = sequence
        .frame_reader(
            Sensor::Stereo,
            FrameOptions {
                right: true,
                ..FrameOptions::default()
            },
        )
        .expect("maps")
        .next()
        .expect("frame")
        .expect("decodes");
    let (equal, near) = agreement(
        &grid_of(&frame.grey),
        &hex_bytes(CV_ORBSLAM2_LEFT_FIXED_GRID),
    );
    assert!(equal >= 0.999 && near == 1.0, "equal {equal}, ±1 {near}");
    // ... and not to the rectification computed from sensor.yaml (another P).
    let (equal_computed, _) = agreement(&grid_of(&frame.grey), &hex_bytes(CV_LEFT_FIXED_GRID));
    assert!(equal_computed < 0.9, "{equal_computed}");
    let _ = std::fs::remove_file(&settings_path);
}

#[test]
fn monocular_euroc_keeps_the_raw_image_and_distortion() {
    let Some(dir) = data_dir() else { return };
    let sequence = dataset::open_sequence(&dir, None).expect("opens");
    let mono = sequence.settings_for(Sensor::Monocular);
    assert_eq!(mono.calibration.fx, 458.654);
    assert_eq!(mono.calibration.k1, -0.28340811);
    let frame = sequence
        .frame_reader(Sensor::Monocular, FrameOptions::default())
        .expect("reader")
        .next()
        .expect("frame")
        .expect("decodes");
    let raw = decode_grey(&sequence.frames[0].image).expect("raw");
    assert_eq!(frame.grey, raw);
}

#[test]
fn dataset_info_says_the_stereo_calibration_is_rectified() {
    let Some(dir) = data_dir() else { return };
    let run = |json: bool| {
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_slamopt"));
        command.args(["dataset", "info"]);
        if json {
            command.arg("--json");
        }
        let output = command.arg(&dir).output().expect("runs");
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        String::from_utf8(output.stdout).expect("UTF-8")
    };
    let value: serde_json::Value = serde_json::from_str(&run(true)).expect("JSON");
    let calibration = &value["calibration"];
    assert_eq!(calibration["sensor"], "stereo");
    let description = calibration["rectification"].as_str().expect("rectified");
    assert!(description.contains("stereo rectified"), "{description}");
    let bf = calibration["bf"].as_f64().expect("bf");
    assert!((bf - 48.0208307332968).abs() < 1e-9, "bf {bf}");
    let fx = calibration["intrinsics"][0].as_f64().expect("fx");
    assert!((fx - 436.24429564709413).abs() < 1e-9, "fx {fx}");
    assert_eq!(calibration["distortion"][0], 0.0);
    let text = run(false);
    assert!(
        text.contains("rectification     stereo rectified"),
        "{text}"
    );
}
