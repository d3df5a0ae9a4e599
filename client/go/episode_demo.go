// Command episode_demo is the Go client of slotvla.v1.PolicyService, generated from
// proto/slotvla/v1/policy.proto (import path "slotvla/v1", the proto's go_package): it starts an
// episode, acts N steps on a flat grey frame with zero proprioception, ends it and prints one JSON
// object {episode_id, steps, actions, variant}. Exit code 1 on a gRPC error, 2 on a bad flag.
//
//	protoc -I proto --go_out=$GOPATH/src --go-grpc_out=$GOPATH/src proto/slotvla/v1/policy.proto
//	go build -o episode_demo ./client/go && ./episode_demo --target localhost:50051 --steps 5
package main

import (
	"context"
	"encoding/json"
	"flag"
	"fmt"
	"os"
	"time"

	"google.golang.org/grpc"
	"google.golang.org/grpc/metadata"
	"google.golang.org/grpc/status"

	pb "slotvla/v1"
)

func fail(code int, format string, args ...interface{}) {
	fmt.Fprintf(os.Stderr, "episode_demo: "+format+"\n", args...)
	os.Exit(code)
}

func check(err error, what string) {
	if err != nil {
		s := status.Convert(err)
		fail(1, "%s failed: code %d: %s", what, s.Code(), s.Message())
	}
}

func main() {
	target := flag.String("target", "localhost:50051", "HOST:PORT of a slotvla serve server")
	steps := flag.Int("steps", 5, "policy steps to act, 1 to 100000")
	seed := flag.Uint("seed", 0, "slot-initialisation seed, 0 to 4294967295 (uint32)")
	pixel := flag.Uint("pixel", 128, "grey level of the synthetic frame, 0 to 255")
	token := flag.String("token", "", "bearer token, when the server has one")
	instruction := flag.String("instruction", "put the black bowl on the plate", "the task")
	flag.Parse()
	if *steps < 1 || *steps > 100000 {
		fail(2, "--steps takes a whole number of steps from 1 to 100000, got %d", *steps)
	}
	if *seed > 4294967295 {
		fail(2, "--seed takes a whole number from 0 to 4294967295 (uint32), got %d", *seed)
	}
	if *pixel > 255 {
		fail(2, "--pixel takes a grey level from 0 to 255, got %d", *pixel)
	}

	ctx, cancel := context.WithTimeout(context.Background(), 60*time.Second)
	defer cancel()
	if *token != "" {
		ctx = metadata.AppendToOutgoingContext(ctx, "authorization", "Bearer "+*token)
	}
	conn, err := grpc.DialContext(ctx, *target, grpc.WithInsecure())
	check(err, "dial")
	defer conn.Close()
	client := pb.NewPolicyServiceClient(conn)

	seed32 := uint32(*seed)
	started, err := client.StartEpisode(ctx, &pb.StartEpisodeRequest{Instruction: *instruction, Seed: &seed32})
	check(err, "StartEpisode")
	info := started.GetModelInfo()
	size := info.GetImageSize()
	frame := make([]byte, int(size)*int(size)*3) // (H, W, 3) RGB, row-major
	for i := range frame {
		frame[i] = byte(*pixel)
	}
	images := make([]*pb.Image, 0, len(info.GetCameras()))
	for _, camera := range info.GetCameras() {
		images = append(images, &pb.Image{Camera: camera, Encoding: pb.Image_RAW_RGB8, Height: size, Width: size, Data: frame})
	}
	proprio := make([]float32, info.GetProprioDim())

	actions := make([][]float32, 0, *steps)
	for step := 0; step < *steps; step++ {
		answer, err := client.Act(ctx, &pb.ActRequest{
			EpisodeId:   started.GetEpisodeId(),
			Step:        uint64(step),
			Observation: &pb.Observation{Images: images, Proprio: proprio},
		})
		check(err, "Act")
		actions = append(actions, answer.GetAction().GetValues())
	}
	ended, err := client.EndEpisode(ctx, &pb.EndEpisodeRequest{EpisodeId: started.GetEpisodeId()})
	check(err, "EndEpisode")

	out, _ := json.Marshal(map[string]interface{}{
		"episode_id": started.GetEpisodeId(), "steps": ended.GetSteps(), "actions": actions, "variant": info.GetVariant(),
	})
	fmt.Println(string(out))
}
